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

/// Window over which guard fallbacks are counted, s.
pub const FALLBACK_WINDOW_S: f64 = 1.0;

/// The daemon's failsafe rule over the guard's decisions: ticks are
/// counted in consecutive windows of [`FALLBACK_WINDOW_S`] at the control
/// rate, and a window in which more than `max_fraction` of the ticks fell
/// back for a reason of the net's own
/// ([`GuardDecision::is_unforced_fallback`]) trips it. The supervisor
/// hands the vehicle back then; `wrenchpilot-sitl eval` and training's
/// validation end the episode there, so what they count as flown is what
/// the daemon flies.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FallbackWindow {
    window_ticks: u32,
    max_fraction: f64,
    ticks: u32,
    fallbacks: u32,
}

impl FallbackWindow {
    /// The rule at `rate_hz` (ticks per second) with the daemon's
    /// `max_fallback_fraction`.
    pub fn new(rate_hz: f64, max_fraction: f64) -> Self {
        FallbackWindow {
            window_ticks: (FALLBACK_WINDOW_S * rate_hz).ceil().max(1.0) as u32,
            max_fraction,
            ticks: 0,
            fallbacks: 0,
        }
    }

    /// Counts one tick's `decision`; at the end of a window that trips the
    /// rule, its `(fallbacks, ticks)`. Either way a full window starts over.
    pub fn tick(&mut self, decision: GuardDecision) -> Option<(u32, u32)> {
        self.ticks += 1;
        if decision.is_unforced_fallback() {
            self.fallbacks += 1;
        }
        if self.ticks < self.window_ticks {
            return None;
        }
        let counted = (self.fallbacks, self.ticks);
        self.reset();
        (counted.0 as f64 > self.max_fraction * counted.1 as f64).then_some(counted)
    }

    /// A new window from the next tick (a new engagement, a new episode).
    pub fn reset(&mut self) {
        self.ticks = 0;
        self.fallbacks = 0;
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
        let reason = self.judge(wrench, thrusts, net_ok);
        self.decide(wrench, thrusts, reason)
    }

    /// [`check`](Self::check) for thrusts already [judged](Self::judge):
    /// `reason` is the judgement (`None`: they passed, and are clipped).
    pub fn decide(
        &mut self,
        wrench: &Wrench,
        thrusts: &mut [f64],
        reason: Option<FallbackReason>,
    ) -> GuardDecision {
        let reason = if self.force {
            Some(FallbackReason::Forced)
        } else {
            reason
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

    /// Whether [`check`](Self::check) would keep the net's `thrusts` for
    /// `wrench` (no fallback forced): finite, within the bounds' tolerance,
    /// and, clipped, within the residual bound. Leaves them as they are.
    pub fn accepts(&self, wrench: &Wrench, thrusts: &[f64], net_ok: bool) -> bool {
        let mut clipped = [0.0; crate::daemon::MAX_MOTORS];
        let Some(clipped) = clipped.get_mut(..thrusts.len()) else {
            return false;
        };
        clipped.copy_from_slice(thrusts);
        self.judge(wrench, clipped, net_ok).is_none()
    }

    /// Why the net's `thrusts` for `wrench` would be replaced, whether or
    /// not a fallback is forced (`None`: they pass, and are clipped to the
    /// bounds in place).
    pub fn judge(
        &self,
        wrench: &Wrench,
        thrusts: &mut [f64],
        net_ok: bool,
    ) -> Option<FallbackReason> {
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

#[cfg(test)]
mod tests {
    use super::*;

    const NET: GuardDecision = GuardDecision::Net;
    const QP: GuardDecision = GuardDecision::Qp(FallbackReason::Residual);
    const FORCED: GuardDecision = GuardDecision::Qp(FallbackReason::Forced);

    #[test]
    fn a_window_trips_only_past_the_fraction_and_only_at_its_end() {
        // 10 ticks a window at 10 Hz; half may fall back.
        let mut w = FallbackWindow::new(10.0, 0.5);
        // Exactly half: no trip.
        for k in 0..10 {
            assert_eq!(w.tick(if k % 2 == 0 { QP } else { NET }), None, "tick {k}");
        }
        // Six of ten: trips at the tenth tick, not before.
        for k in 0..9 {
            assert_eq!(w.tick(if k < 6 { QP } else { NET }), None, "tick {k}");
        }
        assert_eq!(w.tick(NET), Some((6, 10)));
        // The next window starts empty; forced fallbacks never count.
        for _ in 0..9 {
            assert_eq!(w.tick(FORCED), None);
        }
        assert_eq!(w.tick(FORCED), None);
        // A reset drops a half-counted window.
        for _ in 0..8 {
            w.tick(QP);
        }
        w.reset();
        for k in 0..10 {
            assert_eq!(w.tick(if k < 5 { QP } else { NET }), None, "tick {k}");
        }
    }

    #[test]
    fn the_window_is_a_second_of_ticks_rounded_up() {
        // 250 Hz (the daemon's rate): 250 ticks; 100 Hz (eval's): 100.
        for (rate, ticks) in [(250.0, 250u32), (100.0, 100), (2.5, 3)] {
            let mut w = FallbackWindow::new(rate, 0.0);
            for k in 1..ticks {
                assert_eq!(w.tick(QP), None, "{rate} Hz, tick {k}");
            }
            assert_eq!(w.tick(QP), Some((ticks, ticks)), "{rate} Hz");
        }
    }
}
