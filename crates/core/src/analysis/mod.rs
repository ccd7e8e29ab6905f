//! What is known of a loop before it runs: `stability` (the closed loop linearized at the
//! operating point, RK4's limit on dt) and `contraction` (the paper's contraction certificates).

pub mod contraction;
pub mod stability;
