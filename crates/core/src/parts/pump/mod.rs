//! Insulin pumps. A new one is a module here, its WGSL twin in `shaders/parts/pump/`, and one line
//! in `parts::registry`.

pub mod ideal;
pub mod quantized;
