pub mod calibration;
pub mod pattern;
pub mod register;
