pub mod calibration;
pub mod register;
