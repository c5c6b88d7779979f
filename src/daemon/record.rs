//! Flight records in MCAP (the format Foxglove and ROS 2 tools open), and
//! their replay.
//!
//! Four channels, JSON messages with a JSON Schema each, one message per
//! channel per tick (log time = the state's vehicle time, ns; sequence =
//! tick number):
//! - `/wrenchpilot/state`: time_usec, position, velocity (m, m/s, ENU),
//!   attitude_wxyz (body FLU → world ENU), body_rates (rad/s, FLU);
//! - `/wrenchpilot/reference`: t (s since offboard), position, velocity,
//!   acceleration, yaw (the heading held);
//! - `/wrenchpilot/command`: phase, model, observation, box_command, wrench,
//!   unallocated, thrusts (N), controls (u/u_max), guard decision;
//! - `/wrenchpilot/timing`: compute_us, latency_us.
//!
//! The control loop only copies each tick into a bounded queue
//! ([`McapRecorder`] is a [`TickSink`]); a writer thread serializes. A full
//! queue drops the record (counted), never the tick. [`replay`] feeds the
//! recorded states and references through a fresh step and compares every
//! output bit for bit (JSON numbers round-trip f64 exactly).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::time::Duration;

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::link::VehicleEstimate;

use super::guard::{FallbackReason, GuardDecision};
use super::reference::Reference;
use super::run::{Phase, TickRecord, TickSink};
use super::step::ControlStep;
use super::step::IntegralAction;

/// Topics.
pub const STATE_TOPIC: &str = "/wrenchpilot/state";
/// Topics.
pub const REFERENCE_TOPIC: &str = "/wrenchpilot/reference";
/// Topics.
pub const COMMAND_TOPIC: &str = "/wrenchpilot/command";
/// Topics.
pub const TIMING_TOPIC: &str = "/wrenchpilot/timing";

/// Ticks the queue to the writer holds (16 s at 250 Hz).
const QUEUE: usize = 4096;

/// Recording or reading failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// File I/O.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The MCAP layer.
    #[error("{}: MCAP: {message}", path.display())]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The library's message.
        message: String,
    },
    /// A message that does not decode.
    #[error("{}: message {sequence} on {topic}: {message}", path.display())]
    Message {
        /// The file.
        path: PathBuf,
        /// Its topic.
        topic: String,
        /// Its sequence number.
        sequence: u32,
        /// What is wrong.
        message: String,
    },
}

#[derive(Serialize, Deserialize)]
struct StateMsg {
    time_usec: u64,
    position: [f64; 3],
    velocity: [f64; 3],
    attitude_wxyz: [f64; 4],
    body_rates: [f64; 3],
}

#[derive(Serialize, Deserialize)]
struct ReferenceMsg {
    t: f64,
    position: [f64; 3],
    velocity: [f64; 3],
    acceleration: [f64; 3],
    /// Heading to hold, rad ENU (absent in records from before it existed:
    /// east).
    #[serde(default)]
    yaw: f64,
}

#[derive(Serialize, Deserialize)]
struct CommandMsg {
    phase: Phase,
    model: u32,
    observation: Vec<f32>,
    box_command: [f64; 6],
    wrench: [f64; 6],
    unallocated: [f64; 6],
    thrusts: Vec<f64>,
    controls: Vec<f32>,
    guard: String,
    fallback_reason: Option<String>,
}

#[derive(Serialize, Deserialize)]
struct TimingMsg {
    compute_us: f64,
    latency_us: f64,
}

fn schema(title: &str, properties: &[(&str, &str)]) -> String {
    let props: Vec<String> = properties
        .iter()
        .map(|(name, ty)| format!("\"{name}\": {ty}"))
        .collect();
    format!(
        "{{\"$schema\": \"https://json-schema.org/draft/2020-12/schema\", \"title\": \"{title}\", \"type\": \"object\", \"properties\": {{{}}}}}",
        props.join(", ")
    )
}

const NUM: &str = "{\"type\": \"number\"}";
const ARR: &str = "{\"type\": \"array\", \"items\": {\"type\": \"number\"}}";
const STR: &str = "{\"type\": \"string\"}";

/// What the recording run was, stored as the command channel's metadata
/// (replay needs it).
#[derive(Clone, Debug, PartialEq)]
pub struct RecordMeta {
    /// Airframe name.
    pub airframe: String,
    /// Bundle directory.
    pub bundle: String,
    /// Feed-forward on.
    pub feedforward: bool,
    /// The integral action (off in records from before it existed).
    pub integral: IntegralAction,
    /// QP forced.
    pub force_qp: bool,
}

/// Writes ticks to an MCAP file from a background thread.
pub struct McapRecorder {
    tx: Option<SyncSender<TickRecord>>,
    dropped: Arc<AtomicU64>,
    writer: Option<JoinHandle<Result<u64, RecordError>>>,
}

impl McapRecorder {
    /// Creates `path` and starts the writer.
    pub fn create(path: &Path, meta: &RecordMeta) -> Result<Self, RecordError> {
        let file = File::create(path).map_err(|source| RecordError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mcap_err = |e: mcap::McapError| RecordError::Mcap {
            path: path.to_path_buf(),
            message: e.to_string(),
        };
        let mut w = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .library(concat!("wrenchpilot ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .map_err(mcap_err)?;
        let mut channel =
            |topic: &str, title: &str, props: &[(&str, &str)], md: BTreeMap<String, String>| {
                let s = w
                    .add_schema(title, "jsonschema", schema(title, props).as_bytes())
                    .map_err(mcap_err)?;
                w.add_channel(s, topic, "json", &md).map_err(mcap_err)
            };
        let ids = [
            channel(
                STATE_TOPIC,
                "wrenchpilot.State",
                &[
                    ("time_usec", NUM),
                    ("position", ARR),
                    ("velocity", ARR),
                    ("attitude_wxyz", ARR),
                    ("body_rates", ARR),
                ],
                BTreeMap::new(),
            )?,
            channel(
                REFERENCE_TOPIC,
                "wrenchpilot.Reference",
                &[
                    ("t", NUM),
                    ("position", ARR),
                    ("velocity", ARR),
                    ("acceleration", ARR),
                    ("yaw", NUM),
                ],
                BTreeMap::new(),
            )?,
            channel(
                COMMAND_TOPIC,
                "wrenchpilot.Command",
                &[
                    ("phase", STR),
                    ("model", NUM),
                    ("observation", ARR),
                    ("box_command", ARR),
                    ("wrench", ARR),
                    ("unallocated", ARR),
                    ("thrusts", ARR),
                    ("controls", ARR),
                    ("guard", STR),
                    ("fallback_reason", "{\"type\": [\"string\", \"null\"]}"),
                ],
                BTreeMap::from([
                    ("airframe".to_string(), meta.airframe.clone()),
                    ("bundle".to_string(), meta.bundle.clone()),
                    ("feedforward".to_string(), meta.feedforward.to_string()),
                    ("integral_gain".to_string(), meta.integral.gain.to_string()),
                    (
                        "integral_limit_m".to_string(),
                        meta.integral.limit_m.to_string(),
                    ),
                    (
                        "integral_radius_m".to_string(),
                        meta.integral.radius_m.to_string(),
                    ),
                    ("force_qp".to_string(), meta.force_qp.to_string()),
                ]),
            )?,
            channel(
                TIMING_TOPIC,
                "wrenchpilot.Timing",
                &[("compute_us", NUM), ("latency_us", NUM)],
                BTreeMap::new(),
            )?,
        ];
        let (tx, rx) = sync_channel(QUEUE);
        let p = path.to_path_buf();
        let writer = std::thread::Builder::new()
            .name("mcap-writer".into())
            .spawn(move || write_loop(w, ids, rx, p))
            .map_err(|source| RecordError::Io {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(McapRecorder {
            tx: Some(tx),
            dropped: Arc::new(AtomicU64::new(0)),
            writer: Some(writer),
        })
    }

    /// Closes the file; returns the ticks written and dropped.
    pub fn finish(mut self) -> Result<(u64, u64), RecordError> {
        drop(self.tx.take());
        let written = match self.writer.take() {
            Some(h) => h.join().unwrap_or(Ok(0))?,
            None => 0,
        };
        Ok((written, self.dropped.load(Ordering::Relaxed)))
    }
}

/// Writes `ticks` (a flight kept in memory) to `path`.
pub fn write_recording(
    path: &Path,
    meta: &RecordMeta,
    ticks: &[TickRecord],
) -> Result<u64, RecordError> {
    let rec = McapRecorder::create(path, meta)?;
    if let Some(tx) = &rec.tx {
        for t in ticks {
            if tx.send(*t).is_err() {
                break;
            }
        }
    }
    Ok(rec.finish()?.0)
}

impl TickSink for McapRecorder {
    fn record(&mut self, tick: &TickRecord) {
        if let Some(tx) = &self.tx
            && tx.try_send(*tick).is_err()
        {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

fn write_loop(
    mut w: mcap::Writer<BufWriter<File>>,
    ids: [u16; 4],
    rx: Receiver<TickRecord>,
    path: PathBuf,
) -> Result<u64, RecordError> {
    let err = |e: String| RecordError::Mcap {
        path: path.clone(),
        message: e,
    };
    let mut sequence = 0u32;
    for k in rx {
        let time = k.state.time_usec * 1000;
        let n = k.command.motors;
        let q = k.state.attitude.quaternion();
        let (guard, reason) = match k.command.decision {
            GuardDecision::Net => ("net", None),
            GuardDecision::Qp(r) => ("qp", Some(r)),
            GuardDecision::Pinv(r) => ("pinv", Some(r)),
        };
        let bodies = [
            serde_json::to_vec(&StateMsg {
                time_usec: k.state.time_usec,
                position: k.state.position.into(),
                velocity: k.state.velocity.into(),
                attitude_wxyz: [q.w, q.i, q.j, q.k],
                body_rates: k.state.body_rates.into(),
            }),
            serde_json::to_vec(&ReferenceMsg {
                t: k.t,
                position: k.reference.position.into(),
                velocity: k.reference.velocity.into(),
                acceleration: k.reference.acceleration.into(),
                yaw: k.reference.yaw,
            }),
            serde_json::to_vec(&CommandMsg {
                phase: k.phase,
                model: k.model,
                observation: k.command.observation.to_vec(),
                box_command: k.command.box_command,
                wrench: k.command.wrench.to_array(),
                unallocated: k.command.unallocated.to_array(),
                thrusts: k.command.thrusts[..n].to_vec(),
                controls: k.command.controls[..n].to_vec(),
                guard: guard.into(),
                fallback_reason: reason.map(|r: FallbackReason| r.name().into()),
            }),
            serde_json::to_vec(&TimingMsg {
                compute_us: k.compute_s * 1e6,
                latency_us: k.latency_s * 1e6,
            }),
        ];
        for (id, body) in ids.iter().zip(bodies) {
            let body = body.map_err(|e| err(e.to_string()))?;
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: *id,
                    sequence,
                    log_time: time,
                    publish_time: time,
                },
                &body,
            )
            .map_err(|e| err(e.to_string()))?;
        }
        sequence += 1;
    }
    w.finish().map_err(|e| err(e.to_string()))?;
    Ok(sequence as u64)
}

/// One recorded tick, as replay needs it.
#[derive(Clone, Debug)]
pub struct RecordedTick {
    /// The state the step saw.
    pub state: VehicleEstimate,
    /// The reference.
    pub reference: Reference,
    /// Which bundle flew it.
    pub model: u32,
    /// The recorded setpoints.
    pub controls: Vec<f32>,
    /// The recorded thrusts, N.
    pub thrusts: Vec<f64>,
    /// The recorded guard decision name.
    pub guard: String,
}

/// A recording read back.
#[derive(Clone, Debug)]
pub struct Recording {
    /// The command channel's metadata.
    pub meta: RecordMeta,
    /// Every tick, in order.
    pub ticks: Vec<RecordedTick>,
}

/// Reads a recording written by [`McapRecorder`].
pub fn read_recording(path: &Path) -> Result<Recording, RecordError> {
    let bytes =
        crate::files::read_bounded(path, crate::files::RECORD_FILE_LIMIT).map_err(|source| {
            RecordError::Io {
                path: path.to_path_buf(),
                source,
            }
        })?;
    let mcap_err = |e: mcap::McapError| RecordError::Mcap {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let mut states: BTreeMap<u32, StateMsg> = BTreeMap::new();
    let mut refs: BTreeMap<u32, ReferenceMsg> = BTreeMap::new();
    let mut cmds: BTreeMap<u32, CommandMsg> = BTreeMap::new();
    let mut meta = None;
    for m in mcap::MessageStream::new(&bytes).map_err(mcap_err)? {
        let m = m.map_err(mcap_err)?;
        let bad = |e: serde_json::Error| RecordError::Message {
            path: path.to_path_buf(),
            topic: m.channel.topic.clone(),
            sequence: m.sequence,
            message: e.to_string(),
        };
        match m.channel.topic.as_str() {
            STATE_TOPIC => {
                states.insert(m.sequence, serde_json::from_slice(&m.data).map_err(bad)?);
            }
            REFERENCE_TOPIC => {
                refs.insert(m.sequence, serde_json::from_slice(&m.data).map_err(bad)?);
            }
            COMMAND_TOPIC => {
                if meta.is_none() {
                    let md = &m.channel.metadata;
                    let get = |k: &str| md.get(k).cloned().unwrap_or_default();
                    meta = Some(RecordMeta {
                        airframe: get("airframe"),
                        bundle: get("bundle"),
                        feedforward: get("feedforward") == "true",
                        integral: IntegralAction {
                            gain: get("integral_gain").parse().unwrap_or(0.0),
                            limit_m: get("integral_limit_m").parse().unwrap_or(0.0),
                            radius_m: get("integral_radius_m").parse().unwrap_or(0.0),
                        },
                        force_qp: get("force_qp") == "true",
                    });
                }
                cmds.insert(m.sequence, serde_json::from_slice(&m.data).map_err(bad)?);
            }
            _ => {}
        }
    }
    let mut ticks = Vec::with_capacity(cmds.len());
    for (seq, c) in cmds {
        let (Some(s), Some(r)) = (states.remove(&seq), refs.remove(&seq)) else {
            continue;
        };
        let [w, x, y, z] = s.attitude_wxyz;
        ticks.push(RecordedTick {
            state: VehicleEstimate {
                time_usec: s.time_usec,
                position: Vector3::from(s.position),
                velocity: Vector3::from(s.velocity),
                attitude: UnitQuaternion::new_unchecked(Quaternion::new(w, x, y, z)),
                body_rates: Vector3::from(s.body_rates),
            },
            reference: Reference {
                position: Vector3::from(r.position),
                velocity: Vector3::from(r.velocity),
                acceleration: Vector3::from(r.acceleration),
                yaw: r.yaw,
            },
            model: c.model,
            controls: c.controls,
            thrusts: c.thrusts,
            guard: c.guard,
        });
    }
    Ok(Recording {
        meta: meta.unwrap_or(RecordMeta {
            airframe: String::new(),
            bundle: String::new(),
            feedforward: false,
            integral: IntegralAction::OFF,
            force_qp: false,
        }),
        ticks,
    })
}

/// What replay found.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ReplayReport {
    /// Ticks replayed.
    pub ticks: usize,
    /// Ticks whose setpoints or guard decision differ from the record.
    pub mismatches: usize,
    /// Largest |Δ control| seen.
    pub max_control_diff: f64,
    /// Ticks not replayed because a model swap happened (only the first
    /// bundle is replayed).
    pub after_swap: usize,
}

/// Replays `recording` through `step` (built from the recorded bundle,
/// with the recorded settings applied here).
pub fn replay(recording: &Recording, step: &mut ControlStep) -> ReplayReport {
    step.set_feedforward(recording.meta.feedforward);
    step.set_integral(recording.meta.integral);
    step.guard_mut().force_fallback(recording.meta.force_qp);
    let mut report = ReplayReport::default();
    for t in &recording.ticks {
        if t.model != 0 {
            report.after_swap += 1;
            continue;
        }
        report.ticks += 1;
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
