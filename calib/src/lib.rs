pub mod calibration;
pub mod fit;
pub mod io;
pub mod manifest;
pub mod simulate;
