pub mod calibration;
pub mod io;
