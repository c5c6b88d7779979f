//! The guard (DESIGN.md §6): checks the allocation net's thrusts every tick
//! and substitutes the QP expert's solution when they cannot be trusted.
//!
//! A tick falls back when the net's output is non-finite, leaves the rotor
//! bounds by more than [`BOUND_TOLERANCE`] of the thrust range, or misses the
//! requested wrench by more than the bundle's `guard_residual_bound`
//! (`‖F u − w‖₂`, N and N·m mixed). The fallback is the warm-started
//! clarabel QP; if that fails too, the clipped pseudo-inverse. Whatever
//! happens, the thrusts handed on are finite and inside the rotor bounds.

use crate::allocation::{AllocationError, AllocationProblem, Allocator, PinvAllocator, QpExpert};
use crate::wrench::Wrench;

/// How far (fraction of each rotor's thrust range) the net may leave the
/// bounds before the tick falls back; inside it, the thrust is clipped.
pub const BOUND_TOLERANCE: f64 = 0.05;

/// Why the net's thrusts were not used.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FallbackReason {
    /// A thrust was NaN or infinite (or the net failed to run).
    NonFinite,
    /// A thrust left the rotor bounds beyond [`BOUND_TOLERANCE`].
    OutOfBounds,
    /// `‖F u − w‖` exceeded the bundle's residual bound.
    Residual,
    /// Forced by the configuration (benchmarks and tests of the fallback).
    Forced,
}

impl FallbackReason {
    /// A short name for logs and records.
    pub const fn name(self) -> &'static str {
        match self {
            FallbackReason::NonFinite => "non-finite",
            FallbackReason::OutOfBounds => "out-of-bounds",
            FallbackReason::Residual => "residual",
            FallbackReason::Forced => "forced",
        }
    }
}

/// What the guard did on one tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum GuardDecision {
    /// The net's thrusts passed (clipped to the bounds).
    Net,
    /// The QP solution replaced them.
    Qp(FallbackReason),
    /// The QP failed as well: the clipped pseudo-inverse was used.
    Pinv(FallbackReason),
}

impl GuardDecision {
    /// Whether the net's output was replaced.
    pub fn is_fallback(self) -> bool {
        !matches!(self, GuardDecision::Net)
    }

    /// Whether the net's output was replaced for a reason of its own (not
    /// because the configuration forces the QP).
    pub fn is_unforced_fallback(self) -> bool {
        matches!(self, GuardDecision::Qp(r) | GuardDecision::Pinv(r) if r != FallbackReason::Forced)
    }

    /// A short name for logs and records (`net`, `qp`, `pinv`).
    pub const fn name(self) -> &'static str {
        match self {
            GuardDecision::Net => "net",
            GuardDecision::Qp(_) => "qp",
            GuardDecision::Pinv(_) => "pinv",
        }
    }
}

/// Counts of guard decisions since start.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct GuardCounts {
    /// Ticks on the net.
    pub net: u64,
    /// Ticks on the QP.
    pub qp: u64,
    /// Ticks on the clipped pseudo-inverse.
    pub pinv: u64,
}

impl GuardCounts {
    /// Ticks whose net output was replaced.
    pub fn fallbacks(&self) -> u64 {
        self.qp + self.pinv
    }
}

/// The per-airframe guard: the QP expert and pseudo-inverse kept warm.
pub struct Guard {
    problem: AllocationProblem,
    qp: QpExpert,
    pinv: PinvAllocator,
    residual_bound: f64,
    force: bool,
    counts: GuardCounts,
}

impl Guard {
    /// A guard for `problem` accepting net residuals up to `residual_bound`.
    pub fn new(problem: AllocationProblem, residual_bound: f64) -> Result<Self, AllocationError> {
        if !(residual_bound.is_finite() && residual_bound > 0.0) {
            return Err(AllocationError::InvalidProblem(format!(
                "guard residual bound {residual_bound} must be positive"
            )));
        }
        Ok(Guard {
            qp: QpExpert::bounded(problem.clone())?,
            pinv: PinvAllocator::new(problem.clone()),
            problem,
            residual_bound,
            force: false,
            counts: GuardCounts::default(),
        })
    }

    /// Makes every tick fall back to the QP (to measure and test it).
    pub fn force_fallback(&mut self, force: bool) {
        self.force = force;
    }

    /// The residual bound, N and N·m.
    pub fn residual_bound(&self) -> f64 {
        self.residual_bound
    }

    /// Zeroes the counts (after validation probes).
    pub fn reset_counts(&mut self) {
        self.counts = GuardCounts::default();
    }

    /// Decisions so far.
    pub fn counts(&self) -> GuardCounts {
        self.counts
    }

    /// Checks the net's `thrusts` (N, rotor order; `None` if the net failed)
    /// for the request `wrench` and fixes them in place. On return they are
    /// finite and within the rotor bounds.
    pub fn check(&mut self, wrench: &Wrench, thrusts: &mut [f64], net_ok: bool) -> GuardDecision {
        let reason = if self.force {
            Some(FallbackReason::Forced)
        } else {
            self.judge(wrench, thrusts, net_ok)
        };
        let decision = match reason {
            None => GuardDecision::Net,
            Some(reason) => self.fallback(wrench, thrusts, reason),
        };
        match decision {
            GuardDecision::Net => self.counts.net += 1,
            GuardDecision::Qp(_) => self.counts.qp += 1,
            GuardDecision::Pinv(_) => self.counts.pinv += 1,
        }
        decision
    }

    /// `None` when the net's thrusts pass; they are clipped to the bounds.
    fn judge(&self, wrench: &Wrench, thrusts: &mut [f64], net_ok: bool) -> Option<FallbackReason> {
        if !net_ok || thrusts.iter().any(|t| !t.is_finite()) {
            return Some(FallbackReason::NonFinite);
        }
        let (lo, hi) = (self.problem.thrust_min(), self.problem.thrust_max());
        for (i, t) in thrusts.iter_mut().enumerate() {
            let slack = BOUND_TOLERANCE * self.problem.thrust_range(i);
            if *t < lo[i] - slack || *t > hi[i] + slack {
                return Some(FallbackReason::OutOfBounds);
            }
            *t = t.clamp(lo[i], hi[i]);
        }
        (self.problem.residual(thrusts, wrench) > self.residual_bound)
            .then_some(FallbackReason::Residual)
    }

    fn fallback(
        &mut self,
        wrench: &Wrench,
        thrusts: &mut [f64],
        reason: FallbackReason,
    ) -> GuardDecision {
        if wrench.is_finite()
            && self.qp.allocate_into(wrench, thrusts).is_ok()
            && self.in_bounds(thrusts)
        {
            return GuardDecision::Qp(reason);
        }
        if !(wrench.is_finite() && self.pinv.allocate_into(wrench, thrusts).is_ok()) {
            // Nothing sensible to allocate: every rotor at its lower bound.
            for (i, t) in thrusts.iter_mut().enumerate() {
                *t = self.problem.thrust_min()[i];
            }
        }
        GuardDecision::Pinv(reason)
    }

    fn in_bounds(&self, thrusts: &mut [f64]) -> bool {
        let (lo, hi) = (self.problem.thrust_min(), self.problem.thrust_max());
        for (i, t) in thrusts.iter_mut().enumerate() {
            if !t.is_finite() {
                return false;
            }
            // The interior-point solution may sit a hair outside.
            *t = t.clamp(lo[i], hi[i]);
        }
        true
    }
}
