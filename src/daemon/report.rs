//! What a run did: why it ended, its counters and timing percentiles
//! ([`RunReport`], the `--json` of `wrenchpilot run`).

use serde::Serialize;

use super::envelope::Breach;
use super::guard::GuardCounts;
use super::receive::LinkCounters;

/// Why a flight ended.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(tag = "kind", content = "detail", rename_all = "snake_case")]
pub enum EndReason {
    /// The configured duration was flown.
    Completed,
    /// SIGINT/SIGTERM (or the caller's shutdown).
    Shutdown,
    /// A failsafe fired.
    Failsafe(FailsafeReason),
    /// The vehicle left offboard on its own (pilot or autopilot).
    ModeChanged(String),
    /// The vehicle refused or never acknowledged a command.
    CommandFailed(String),
}

/// What made the daemon stop commanding.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FailsafeReason {
    /// No state for more than `stale_periods` control periods.
    StaleState,
    /// The vehicle sent a NaN/infinite or corrupt state.
    NonFiniteState(String),
    /// No heartbeat for `link_timeout_s`, or the link failed.
    LinkLost,
    /// `deadline_misses` ticks in a row were late.
    DeadlineOverrun,
    /// The control step could not produce a command.
    StepFault(String),
    /// The state left the flight envelope.
    Envelope(Breach),
    /// The guard replaced the net on too many of a second's ticks.
    GuardFallbacks {
        /// Fallbacks in the window.
        fallbacks: u32,
        /// Ticks in the window.
        ticks: u32,
    },
    /// The set-point was too far from the vehicle when control would begin, m.
    SetpointTooFar(f64),
}

impl FailsafeReason {
    /// A short human-readable reason (STATUSTEXT, logs).
    pub fn text(&self) -> String {
        match self {
            FailsafeReason::Envelope(b) => format!("outside the envelope ({b})"),
            FailsafeReason::GuardFallbacks { fallbacks, ticks } => {
                format!("guard fell back on {fallbacks} of {ticks} ticks")
            }
            FailsafeReason::SetpointTooFar(d) => format!("set-point {d:.2} m away"),
            FailsafeReason::StaleState => "stale state".into(),
            FailsafeReason::NonFiniteState(f) => format!("bad state ({f})"),
            FailsafeReason::LinkLost => "link lost".into(),
            FailsafeReason::DeadlineOverrun => "deadline overrun".into(),
            FailsafeReason::StepFault(f) => format!("step fault ({f})"),
        }
    }
}

/// Percentiles of a set of durations, µs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Percentiles {
    /// Samples.
    pub count: usize,
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
}

impl Percentiles {
    /// Of `samples` (seconds); reported in µs.
    pub fn of(samples: &[f64]) -> Self {
        if samples.is_empty() {
            return Percentiles::default();
        }
        let mut s = samples.to_vec();
        s.sort_by(f64::total_cmp);
        let at = |q: f64| s[((q * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1] * 1e6;
        Percentiles {
            count: s.len(),
            p50: at(0.5),
            p99: at(0.99),
            max: s[s.len() - 1] * 1e6,
        }
    }
}

/// Timing samples kept for the report's percentiles: the last
/// [`TIMING_SAMPLES`] (4.4 min at 250 Hz), so a run without end keeps its
/// memory flat.
pub const TIMING_SAMPLES: usize = 1 << 16;

/// The last [`TIMING_SAMPLES`] values pushed (a ring).
pub(crate) struct Window {
    pub(crate) values: Vec<f64>,
    next: usize,
}

impl Window {
    pub(crate) fn new() -> Self {
        Window {
            values: Vec::with_capacity(TIMING_SAMPLES),
            next: 0,
        }
    }

    pub(crate) fn push(&mut self, v: f64) {
        if self.values.len() < TIMING_SAMPLES {
            self.values.push(v);
        } else {
            self.values[self.next] = v;
            self.next = (self.next + 1) % TIMING_SAMPLES;
        }
    }
}

/// What a run did.
#[derive(Clone, Debug, Serialize)]
pub struct RunReport {
    /// Why it ended.
    pub end: EndReason,
    /// Whether the vehicle acknowledged the hand-back to hold.
    pub handed_back: bool,
    /// Control ticks (setpoints sent), all phases.
    pub ticks: u64,
    /// Ticks in offboard.
    pub offboard_ticks: u64,
    /// Offboard time flown, s (vehicle clock).
    pub offboard_s: f64,
    /// Guard decisions.
    pub guard: GuardCounts,
    /// Late ticks.
    pub deadline_misses: u64,
    /// State frame received → setpoint frame sent, offboard ticks (the last
    /// [`TIMING_SAMPLES`]).
    pub latency_us: Percentiles,
    /// The control step alone, offboard ticks (the last [`TIMING_SAMPLES`]).
    pub compute_us: Percentiles,
    /// What the receive task counted.
    pub link: LinkCounters,
    /// Model swaps.
    pub swaps: SwapCounts,
    /// Times control was taken (each pilot switch into offboard, or the
    /// daemon's own engagement).
    pub engagements: u64,
    /// States dropped for their stamp (far backwards, or leaping ahead).
    pub clock_faults: u64,
    /// States dropped as late datagrams (stamped behind the last one flown).
    pub out_of_order: u64,
    /// States with the stamp of the last one answered (a re-sent
    /// datagram): answered with the same command again, not flown twice.
    pub repeated_states: u64,
    /// Ticks not streamed before engagement: the state was outside the
    /// envelope, the set-point too far, or the vehicle in offboard without
    /// an operator switch seen.
    pub envelope_holds: u64,
    /// For a stale-state or link-lost failsafe: how long the last state
    /// (or heartbeat) was old when it fired, ms.
    pub failsafe_after_ms: Option<f64>,
    /// Motors declared failed from ESC telemetry (index from 0), in order;
    /// from then on allocated around through the QP expert.
    pub failed_motors: Vec<usize>,
}

/// What happened to model swap requests.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SwapCounts {
    /// Bundles swapped in.
    pub accepted: u64,
    /// Bundles refused.
    pub rejected: u64,
    /// Why the last refusal happened.
    pub last_error: Option<String>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_timing_window_keeps_the_last_samples_only() {
        let mut w = Window::new();
        for k in 0..(TIMING_SAMPLES + 10) {
            w.push(k as f64);
        }
        assert_eq!(w.values.len(), TIMING_SAMPLES);
        let min = w.values.iter().copied().fold(f64::INFINITY, f64::min);
        assert_eq!(min, 10.0, "the oldest ten were replaced");
        assert_eq!(
            Percentiles::of(&w.values).max,
            (TIMING_SAMPLES + 9) as f64 * 1e6
        );
    }

    #[test]
    fn percentiles_are_nearest_rank_in_microseconds() {
        let s: Vec<f64> = (1..=100).map(|k| k as f64 * 1e-6).collect();
        let p = Percentiles::of(&s);
        assert_eq!(p.count, 100);
        assert!((p.p50 - 50.0).abs() < 1e-9, "{p:?}");
        assert!((p.p99 - 99.0).abs() < 1e-9, "{p:?}");
        assert!((p.max - 100.0).abs() < 1e-9, "{p:?}");
        assert_eq!(Percentiles::of(&[]), Percentiles::default());
    }
}
