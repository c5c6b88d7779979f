//! wrenchpilot-sitl: the simulator and training side of wrenchpilot
//! (DESIGN.md §2). So far: the SITL [`plant`] and the [`mod@bench`] table.

pub mod bench;
pub mod plant;
