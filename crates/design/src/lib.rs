//! The analyses that search over trials: certified gain design (`design`), CMA-ES tuning
//! (`tune`) and identification of the IVP model from a plant (`identify`). Above the drivers.

use aptrial_core::{analysis, error, metrics, parts, sim, trial};
use aptrial_run::{report, run};

pub mod design;
pub mod identify;
pub mod tune;
