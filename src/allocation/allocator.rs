//! The one interface every allocation method sits behind.

use std::fmt;
use std::str::FromStr;

use super::{AllocationError, AllocationProblem};
use crate::wrench::Wrench;

/// Allocation methods, by their CLI names.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Method {
    /// `qp`: the lexicographic QP expert on clarabel, with thrust bounds.
    Qp,
    /// `qp-unbounded`: the same without bounds (minimum-norm pseudo-inverse).
    QpUnbounded,
    /// `qp-active-set`: the bounded expert solved by the exact active-set
    /// fast path (same answer as `qp` to ~1e-7 of the thrust range).
    QpActiveSet,
    /// `pinv`: Moore–Penrose pseudo-inverse, then clipped to the bounds.
    Pinv,
    /// `net`: a trained allocation net from a model directory
    /// (`wrenchpilot::policy::NetAllocator`).
    Net,
}

impl Method {
    /// All methods.
    pub const ALL: [Method; 5] = [
        Method::Qp,
        Method::QpUnbounded,
        Method::QpActiveSet,
        Method::Pinv,
        Method::Net,
    ];

    /// The CLI name.
    pub const fn name(self) -> &'static str {
        match self {
            Method::Qp => "qp",
            Method::QpUnbounded => "qp-unbounded",
            Method::QpActiveSet => "qp-active-set",
            Method::Pinv => "pinv",
            Method::Net => "net",
        }
    }
}

impl fmt::Display for Method {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                let names: Vec<_> = Method::ALL.iter().map(|m| m.name()).collect();
                format!(
                    "unknown allocation method `{s}` (expected one of: {})",
                    names.join(", ")
                )
            })
    }
}

/// The result of one allocation: thrusts and what they achieve. The
/// unallocated wrench is a first-class output (PX4 `control_allocator` style).
#[derive(Clone, Debug, PartialEq)]
pub struct Allocation {
    /// Per-rotor thrusts, N, rotor order.
    pub thrusts: Vec<f64>,
    /// `F u`, the wrench the thrusts produce.
    pub achieved: Wrench,
    /// `achieved − requested`: what could not be allocated.
    pub unallocated: Wrench,
}

/// Wrench → per-rotor thrusts.
pub trait Allocator {
    /// Which method this is.
    fn method(&self) -> Method;

    /// The problem it solves.
    fn problem(&self) -> &AllocationProblem;

    /// Writes the thrusts (N) for `wrench` into `thrusts` (length n). Does not
    /// allocate on the fast paths.
    fn allocate_into(
        &mut self,
        wrench: &Wrench,
        thrusts: &mut [f64],
    ) -> Result<(), AllocationError>;

    /// Allocates and reports the achieved and unallocated wrench.
    fn allocate(&mut self, wrench: &Wrench) -> Result<Allocation, AllocationError> {
        let mut thrusts = vec![0.0; self.problem().rotor_count()];
        self.allocate_into(wrench, &mut thrusts)?;
        let achieved = self.problem().achieved(&thrusts);
        Ok(Allocation {
            unallocated: Wrench(achieved.0 - wrench.0),
            achieved,
            thrusts,
        })
    }
}

/// Builds the allocator of a method that needs nothing but the problem
/// (`net` needs a model directory: see `wrenchpilot::policy::NetAllocator`).
pub fn allocator(
    method: Method,
    problem: AllocationProblem,
) -> Result<Box<dyn Allocator + Send>, AllocationError> {
    Ok(match method {
        Method::Qp => Box::new(super::QpExpert::bounded(problem)?),
        Method::QpUnbounded => Box::new(super::QpExpert::unbounded(problem)?),
        Method::QpActiveSet => Box::new(super::ActiveSetExpert::new(problem)?),
        Method::Pinv => Box::new(super::PinvAllocator::new(problem)),
        Method::Net => {
            return Err(AllocationError::InvalidProblem(
                "the `net` method needs a trained allocation net (give --models DIR)".into(),
            ));
        }
    })
}
