//! Controllers. A new one is a module here, its WGSL twin in `shaders/parts/controller/`, and one
//! line in `parts::registry`.

pub mod basal;
pub mod basal_bolus;
pub mod model;
pub mod observer_feedback;
pub mod observer_feedback_sets;
pub mod pid;
