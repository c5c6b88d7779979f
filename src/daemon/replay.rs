//! Replay of a flight record: the control step's ticks through fresh steps
//! ([`replay_with`]), and the whole supervisor re-driven from its journal
//! ([`replay_supervisor`]), each compared with what was recorded, bit for
//! bit.

use std::time::Duration;

use serde::Serialize;

use super::clock::ScriptedClock;
use super::record::{RecordMeta, Recording};
use super::report::EndReason;
use super::step::ControlStep;
use super::supervisor::{ActionRecord, InputRecord, Supervisor};
use super::tick::NoSink;

/// What replay found.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ReplayReport {
    /// Ticks replayed.
    pub ticks: usize,
    /// Ticks whose setpoints or guard decision differ from the record.
    pub mismatches: usize,
    /// Largest |Δ control| seen.
    pub max_control_diff: f64,
    /// Ticks after a model swap not replayed (their bundle is not named
    /// or does not load).
    pub after_swap: usize,
    /// Why a swapped-in bundle could not be replayed, per model.
    pub bundle_errors: Vec<String>,
    /// Why the record ended early, when it did.
    pub truncated: Option<String>,
    /// The supervisor re-driven from the record's journal (`None`: the
    /// record has none, or it was not asked for).
    pub supervisor: Option<SupervisorReplay>,
}

pub(crate) fn configure(step: &mut ControlStep, meta: &RecordMeta) {
    step.configure(&meta.step);
}

/// Replays the ticks of model 0 (the first bundle) through `step` (built
/// from the recorded bundle; the recorded settings are applied here); the
/// ticks after a model swap are counted in `after_swap`.
pub fn replay(recording: &Recording, step: &mut ControlStep) -> ReplayReport {
    replay_with(recording, step, |_, _| {
        Err("model swaps are replayed only with a loader".to_string())
    })
}

/// Replays every tick with the bundle that flew it: model 0 through
/// `first`, each swapped-in model through a step `load` builds from the
/// bundle directory the record names (a fresh step, as the daemon's swap
/// starts one).
pub fn replay_with(
    recording: &Recording,
    first: &mut ControlStep,
    mut load: impl FnMut(u32, &str) -> Result<ControlStep, String>,
) -> ReplayReport {
    configure(first, &recording.meta);
    let mut report = ReplayReport {
        truncated: recording.truncated.clone(),
        ..ReplayReport::default()
    };
    let mut model = 0u32;
    let mut swapped: Option<Option<ControlStep>> = None;
    for t in &recording.ticks {
        if t.model != model {
            model = t.model;
            let built = match recording.models.get(&model) {
                Some(bundle) => {
                    load(model, bundle).map_err(|e| format!("model {model} ({bundle}): {e}"))
                }
                None => Err(format!("model {model}: the record names no bundle")),
            };
            swapped = Some(match built {
                Ok(mut s) => {
                    configure(&mut s, &recording.meta);
                    Some(s)
                }
                Err(e) => {
                    report.bundle_errors.push(e);
                    None
                }
            });
        }
        let step = match &mut swapped {
            None => &mut *first,
            Some(Some(s)) => s,
            Some(None) => {
                report.after_swap += 1;
                continue;
            }
        };
        report.ticks += 1;
        if let Some(config) = &recording.meta.daemon {
            step.hold_integral(config.integral_held_at(t.t));
        }
        let same = match step.step(&t.state, &t.reference, Duration::ZERO) {
            Ok(c) => {
                let mut same = c.decision.name() == t.guard && c.motors == t.controls.len();
                for (a, b) in c.active_controls().iter().zip(&t.controls) {
                    report.max_control_diff = report.max_control_diff.max((a - b).abs() as f64);
                    same &= a.to_bits() == b.to_bits();
                }
                for (a, b) in c.thrusts.iter().zip(&t.thrusts) {
                    same &= a.to_bits() == b.to_bits();
                }
                same
            }
            Err(_) => false,
        };
        if !same {
            report.mismatches += 1;
        }
    }
    report
}

/// What re-driving the supervisor from a record's journal found.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SupervisorReplay {
    /// Journal entries fed to the fresh supervisor.
    pub inputs: usize,
    /// Entries after which its actions or its clock reads differ from the
    /// record's.
    pub mismatches: usize,
    /// The first difference, described.
    pub first_mismatch: Option<String>,
    /// Why the replay stopped before the journal's end (a swapped-in
    /// bundle that does not load), or why the journal ends early (an entry
    /// dropped by a full queue, a record cut short).
    pub stopped: Option<String>,
    /// How the replayed run ended, if it did.
    pub end: Option<EndReason>,
}

/// Re-drives a fresh supervisor, with the recorded daemon configuration
/// and `first` as its step, through every input of the record's journal,
/// on a clock that gives back the recorded reads, and compares the actions
/// of each input with the recorded ones. Each accepted swap's bundle is
/// built with `load` from the directory the record names. `None`: the
/// record has no journal (or no configuration to run it with).
pub fn replay_supervisor(
    recording: &Recording,
    first: ControlStep,
    mut load: impl FnMut(&str) -> Result<ControlStep, String>,
) -> Option<SupervisorReplay> {
    let config = recording.meta.daemon.as_ref()?;
    if recording.journal.is_empty() {
        return None;
    }
    let clock = ScriptedClock::new();
    let epoch = clock.epoch();
    let mut sup = Supervisor::new(config, first, Box::new(clock.clone()));
    let mut report = SupervisorReplay {
        stopped: match (&recording.journal_gap, &recording.truncated) {
            (Some(k), _) => Some(format!("the journal misses entry {k}: replayed up to it")),
            (None, Some(why)) => Some(format!("the record is cut short: {why}")),
            (None, None) => None,
        },
        ..SupervisorReplay::default()
    };
    for (k, entry) in recording.journal.iter().enumerate() {
        let input = match (&entry.input, entry.input.input(epoch)) {
            (_, Some(i)) => i,
            (InputRecord::Swap { bundle, error }, None) => super::supervisor::Input::Swap {
                bundle: bundle.into(),
                validated: match error {
                    Some(e) => Err(e.clone()),
                    None => match load(bundle) {
                        Ok(s) => Ok(Box::new(s)),
                        Err(e) => {
                            report.stopped = Some(format!(
                                "entry {k}: the swapped-in bundle {bundle} does not load: {e}"
                            ));
                            break;
                        }
                    },
                },
            },
            (other, None) => unreachable!("only swaps need a step: {other:?}"),
        };
        clock.push(&entry.clock_ns);
        let overruns = clock.overruns();
        let actions: Vec<ActionRecord> = sup
            .process(input, &mut NoSink)
            .iter()
            .map(ActionRecord::of)
            .collect();
        report.inputs += 1;
        let left = clock.discard();
        let extra = clock.overruns() - overruns;
        let differs = if actions != entry.actions {
            Some(format!(
                "entry {k} ({:?}): recorded {:?}, replayed {:?}",
                entry.input, entry.actions, actions
            ))
        } else if left > 0 || extra > 0 {
            Some(format!(
                "entry {k} ({:?}): the clock was read {} times, recorded {}",
                entry.input,
                entry.clock_ns.len() + extra as usize - left,
                entry.clock_ns.len()
            ))
        } else {
            None
        };
        if let Some(d) = differs {
            report.mismatches += 1;
            report.first_mismatch.get_or_insert(d);
        }
    }
    if sup.is_done() {
        report.end = sup.report(Default::default()).map(|r| r.end);
    }
    Some(report)
}
