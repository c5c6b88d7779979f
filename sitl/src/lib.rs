//! wrenchpilot-sitl: the simulator and training side of wrenchpilot
//! (DESIGN.md §2): the SITL [`plant`], the networks ([`nn`], [`onnx`]
//! export), allocation-net [`train`]ing, result files ([`report`]) and the
//! [`mod@bench`] table.

pub mod bench;
pub mod env;
pub mod eval;
pub mod fly;
pub mod library;
pub mod nn;
pub mod onnx;
pub mod plant;
pub mod report;
pub mod serve;
pub mod train;
