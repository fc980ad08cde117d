pub mod calibration;
pub mod lut;
pub mod pattern;
pub mod register;
