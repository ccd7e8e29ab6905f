//! Patient models. A new one is a module here, its WGSL twin in `shaders/parts/model/`, and one
//! line in `parts::registry`.

pub mod hovorka;
pub mod ivp;
