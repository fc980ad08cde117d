pub mod calibration;
pub mod freeform;
pub mod lut;
pub mod pattern;
pub mod register;
