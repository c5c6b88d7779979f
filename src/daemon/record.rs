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
//! - `/wrenchpilot/model`: one message per accepted model swap (model
//!   number, bundle directory), so replay flies each tick with the bundle
//!   that flew it.
//! - `/wrenchpilot/supervisor`: the supervisor's journal, one
//!   [`JournalEntry`] per input it took (log time: its first clock read,
//!   ns since the daemon started; sequence: entry number), with the
//!   daemon's whole configuration as the channel's `daemon_config`
//!   metadata (JSON), so replay re-drives a fresh supervisor through the
//!   flight ([`super::replay_supervisor`]).
//!
//! The control loop only copies each tick into a bounded queue
//! ([`McapRecorder`] is a [`TickSink`]); a writer thread serializes. A full
//! queue drops the record (counted), never the tick. The writer closes an
//! MCAP chunk and flushes it to the file every [`FLUSH_INTERVAL`]: a crash
//! (SIGKILL, power loss) loses at most that much, and [`read_recording`]
//! reads a file cut short up to its last complete chunk. A record is
//! never overwritten: the file must not exist (a directory given as the
//! path gets a new `flight-<unix time>-<pid>.mcap` in it per run).
//! [`super::replay`] feeds the recorded states and references through
//! fresh steps and compares every output bit for bit (JSON numbers
//! round-trip f64 exactly).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::thread::JoinHandle;
use std::time::Duration;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::link::VehicleEstimate;

use super::config::DaemonConfig;
use super::guard::{FallbackReason, GuardDecision};
use super::reference::Reference;
use super::step::{IntegralAction, StepSettings};
use super::supervisor::JournalEntry;
use super::tick::{Phase, StateRecord, TickRecord, TickSink};

/// Topics.
pub const STATE_TOPIC: &str = "/wrenchpilot/state";
/// Topics.
pub const REFERENCE_TOPIC: &str = "/wrenchpilot/reference";
/// Topics.
pub const COMMAND_TOPIC: &str = "/wrenchpilot/command";
/// Topics.
pub const TIMING_TOPIC: &str = "/wrenchpilot/timing";
/// Topics.
pub const MODEL_TOPIC: &str = "/wrenchpilot/model";
/// Topics.
pub const SUPERVISOR_TOPIC: &str = "/wrenchpilot/supervisor";

/// Largest chunk, bytes (about 50 ticks): chunks also close by size.
pub const CHUNK_BYTES: u64 = 64 << 10;

/// How often the writer closes a chunk and flushes it to the file: what a
/// crash can lose at most.
pub const FLUSH_INTERVAL: Duration = Duration::from_millis(100);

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
struct ModelMsg {
    model: u32,
    bundle: String,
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
    /// The control step's settings (records from before a setting existed
    /// read it as off: the integral action, the height decoupling).
    pub step: StepSettings,
    /// The daemon's whole configuration, as the supervisor ran with it:
    /// with it the supervisor's journal is recorded (absent in records
    /// from before the journal existed).
    pub daemon: Option<DaemonConfig>,
}

/// What the writer thread is sent.
enum Item {
    Tick(Box<TickRecord>),
    Swap(u32, String),
    Journal(Box<JournalEntry>),
}

/// Where a run records: `path` itself, which must not exist, or for an
/// existing directory a new `flight-<unix time>-<pid>.mcap` in it.
pub fn record_file(path: &Path) -> PathBuf {
    if path.is_dir() {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        path.join(format!("flight-{secs}-{}.mcap", std::process::id()))
    } else {
        path.to_path_buf()
    }
}

/// Writes ticks to an MCAP file from a background thread.
pub struct McapRecorder {
    tx: Option<SyncSender<Item>>,
    dropped: Arc<AtomicU64>,
    /// Whether the supervisor's journal is kept (the config is known).
    journal: bool,
    journal_dropped: Arc<AtomicU64>,
    writer: Option<JoinHandle<Result<u64, RecordError>>>,
}

impl McapRecorder {
    /// Creates `path` (refused if it exists: records are never
    /// overwritten) and starts the writer.
    pub fn create(path: &Path, meta: &RecordMeta) -> Result<Self, RecordError> {
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(|source| RecordError::Io {
                path: path.to_path_buf(),
                source: if source.kind() == std::io::ErrorKind::AlreadyExists {
                    std::io::Error::new(
                        source.kind(),
                        "exists: a flight record is never overwritten (give a new file, or a directory)",
                    )
                } else {
                    source
                },
            })?;
        let mcap_err = |e: mcap::McapError| RecordError::Mcap {
            path: path.to_path_buf(),
            message: e.to_string(),
        };
        let mut w = mcap::WriteOptions::new()
            .compression(None)
            .chunk_size(Some(CHUNK_BYTES))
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
                    ("feedforward".to_string(), meta.step.feedforward.to_string()),
                    (
                        "height_decoupling".to_string(),
                        meta.step.height_decoupling.to_string(),
                    ),
                    (
                        "latency_compensation_ms".to_string(),
                        (meta.step.latency_s * 1e3).to_string(),
                    ),
                    (
                        "integral_gain".to_string(),
                        meta.step.integral.gain.to_string(),
                    ),
                    (
                        "integral_limit_m".to_string(),
                        meta.step.integral.limit_m.to_string(),
                    ),
                    (
                        "integral_radius_m".to_string(),
                        meta.step.integral.radius_m.to_string(),
                    ),
                    ("force_qp".to_string(), meta.step.force_qp.to_string()),
                ]),
            )?,
            channel(
                TIMING_TOPIC,
                "wrenchpilot.Timing",
                &[("compute_us", NUM), ("latency_us", NUM)],
                BTreeMap::new(),
            )?,
            channel(
                MODEL_TOPIC,
                "wrenchpilot.Model",
                &[("model", NUM), ("bundle", STR)],
                BTreeMap::new(),
            )?,
            channel(
                SUPERVISOR_TOPIC,
                "wrenchpilot.JournalEntry",
                &[
                    ("input", "{\"type\": \"object\"}"),
                    ("clock_ns", ARR),
                    ("actions", "{\"type\": \"array\"}"),
                ],
                match &meta.daemon {
                    Some(c) => BTreeMap::from([(
                        "daemon_config".to_string(),
                        serde_json::to_string(c).map_err(|e| RecordError::Mcap {
                            path: path.to_path_buf(),
                            message: format!("daemon config: {e}"),
                        })?,
                    )]),
                    None => BTreeMap::new(),
                },
            )?,
        ];
        // The header, schemas and channels reach the file before any tick.
        w.flush().map_err(mcap_err)?;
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
            journal: meta.daemon.is_some(),
            journal_dropped: Arc::new(AtomicU64::new(0)),
            writer: Some(writer),
        })
    }

    /// Records `tick`, waiting for room in the queue (for simulations whose
    /// clock waits; the daemon's loop uses [`TickSink::record`], which
    /// never waits and counts what it drops).
    pub fn record_waiting(&mut self, tick: &TickRecord) {
        if let Some(tx) = &self.tx
            && tx.send(Item::Tick(Box::new(*tick))).is_err()
        {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Records a journal entry, waiting for room in the queue (see
    /// [`McapRecorder::record_waiting`]).
    pub fn journal_waiting(&mut self, entry: JournalEntry) {
        if let Some(tx) = &self.tx
            && tx.send(Item::Journal(Box::new(entry))).is_err()
        {
            self.journal_dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Journal entries dropped for a full queue (the journal then ends at
    /// the first one missing, for replay).
    pub fn journal_dropped(&self) -> u64 {
        self.journal_dropped.load(Ordering::Relaxed)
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
            if tx.send(Item::Tick(Box::new(*t))).is_err() {
                break;
            }
        }
    }
    Ok(rec.finish()?.0)
}

impl TickSink for McapRecorder {
    fn record(&mut self, tick: &TickRecord) {
        if let Some(tx) = &self.tx
            && tx.try_send(Item::Tick(Box::new(*tick))).is_err()
        {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn model_swapped(&mut self, model: u32, bundle: &Path) {
        if let Some(tx) = &self.tx {
            // Not dropped when the queue is full: replay needs it.
            let _ = tx.send(Item::Swap(model, bundle.display().to_string()));
        }
    }

    fn wants_journal(&self) -> bool {
        self.journal
    }

    fn journal(&mut self, entry: JournalEntry) {
        if let Some(tx) = &self.tx
            && tx.try_send(Item::Journal(Box::new(entry))).is_err()
        {
            self.journal_dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

fn write_loop(
    mut w: mcap::Writer<BufWriter<File>>,
    ids: [u16; 6],
    rx: Receiver<Item>,
    path: PathBuf,
) -> Result<u64, RecordError> {
    let err = |e: String| RecordError::Mcap {
        path: path.clone(),
        message: e,
    };
    let mut sequence = 0u32;
    let mut swaps = 0u32;
    let mut entries = 0u32;
    let mut last_flush = std::time::Instant::now();
    let mut unflushed = false;
    loop {
        let item = match rx.recv_timeout(FLUSH_INTERVAL) {
            Ok(item) => Some(item),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => None,
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
        };
        if unflushed && last_flush.elapsed() >= FLUSH_INTERVAL {
            w.flush().map_err(|e| err(e.to_string()))?;
            last_flush = std::time::Instant::now();
            unflushed = false;
        }
        let k = match item {
            None => continue,
            Some(Item::Swap(model, bundle)) => {
                let body = serde_json::to_vec(&ModelMsg { model, bundle })
                    .map_err(|e| err(e.to_string()))?;
                w.write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: ids[4],
                        sequence: swaps,
                        log_time: 0,
                        publish_time: 0,
                    },
                    &body,
                )
                .map_err(|e| err(e.to_string()))?;
                swaps += 1;
                unflushed = true;
                continue;
            }
            Some(Item::Journal(e)) => {
                let body = serde_json::to_vec(&*e).map_err(|e| err(e.to_string()))?;
                let time = e.clock_ns.first().map_or(0, |&ns| ns.max(0) as u64);
                w.write_to_known_channel(
                    &mcap::records::MessageHeader {
                        channel_id: ids[5],
                        sequence: entries,
                        log_time: time,
                        publish_time: time,
                    },
                    &body,
                )
                .map_err(|e| err(e.to_string()))?;
                entries += 1;
                unflushed = true;
                continue;
            }
            Some(Item::Tick(k)) => k,
        };
        unflushed = true;
        let time = k.state.time_usec * 1000;
        let n = k.command.motors;
        let (guard, reason) = match k.command.decision {
            GuardDecision::Net => ("net", None),
            GuardDecision::Qp(r) => ("qp", Some(r)),
            GuardDecision::Pinv(r) => ("pinv", Some(r)),
        };
        let bodies = [
            serde_json::to_vec(&StateRecord::of(&k.state)),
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
        for (id, body) in ids[..4].iter().zip(bodies) {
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
    /// Time since offboard began, s (negative before).
    pub t: f64,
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
    /// The bundle of each model swapped in (model number → directory);
    /// model 0 is `meta.bundle`.
    pub models: BTreeMap<u32, String>,
    /// Why reading stopped before the file's end, when it did (a file cut
    /// short by a crash: everything up to its last complete chunk is read).
    pub truncated: Option<String>,
    /// The supervisor's journal up to its first missing entry (empty in
    /// records without one).
    pub journal: Vec<JournalEntry>,
    /// The first entry missing before the journal's last (dropped for a
    /// full queue), when one is.
    pub journal_gap: Option<u32>,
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
    parse_recording(&bytes, path)
}

/// Daemon settings added after records were first written: a record from
/// before one existed was flown without it (switches off; the trajectory
/// ramp 0 s, a Lissajous started at full speed).
const SETTINGS_ADDED_LATER: [&str; 5] = [
    "height_decoupling",
    "tracking_preview",
    "periodic_correction",
    "integral_waits_first_period",
    "trajectory_ramp_s",
];

/// What a setting of [`SETTINGS_ADDED_LATER`] reads as in a record from
/// before it existed.
fn before_it_existed(key: &str) -> serde_json::Value {
    match key {
        "trajectory_ramp_s" => serde_json::Value::from(0.0),
        _ => serde_json::Value::Bool(false),
    }
}

/// The daemon configuration a record carries (JSON). A key the record does
/// not have takes its default, except [`SETTINGS_ADDED_LATER`], which read
/// as off.
fn daemon_config_of(json: &str) -> Result<DaemonConfig, serde_json::Error> {
    let mut value: serde_json::Value = serde_json::from_str(json)?;
    if let Some(map) = value.as_object_mut() {
        for key in SETTINGS_ADDED_LATER {
            map.entry(key).or_insert_with(|| before_it_existed(key));
        }
    }
    serde_json::from_value(value)
}

/// Parses the bytes of a recording (`path` names it in errors).
pub fn parse_recording(bytes: &[u8], path: &Path) -> Result<Recording, RecordError> {
    let mcap_err = |e: mcap::McapError| RecordError::Mcap {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let mut states: BTreeMap<u32, StateRecord> = BTreeMap::new();
    let mut refs: BTreeMap<u32, ReferenceMsg> = BTreeMap::new();
    let mut cmds: BTreeMap<u32, CommandMsg> = BTreeMap::new();
    let mut meta = None;
    let mut models = BTreeMap::new();
    let mut truncated = None;
    let mut journal: BTreeMap<u32, JournalEntry> = BTreeMap::new();
    let mut daemon: Option<DaemonConfig> = None;
    // A record whose declared lengths do not fit in it would make the mcap
    // crate allocate what it declares: read only what comes before it.
    let bytes = match super::mcap_lengths::first_bad_record(bytes) {
        Some((at, why)) => {
            truncated = Some(why);
            &bytes[..at]
        }
        None => bytes,
    };
    for m in mcap::MessageStream::new(bytes).map_err(mcap_err)? {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                // What came before is intact (complete chunks); a crash
                // leaves the rest unfinished.
                truncated.get_or_insert(e.to_string());
                break;
            }
        };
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
                        step: StepSettings {
                            feedforward: get("feedforward") == "true",
                            height_decoupling: get("height_decoupling") == "true",
                            integral: IntegralAction {
                                gain: get("integral_gain").parse().unwrap_or(0.0),
                                limit_m: get("integral_limit_m").parse().unwrap_or(0.0),
                                radius_m: get("integral_radius_m").parse().unwrap_or(0.0),
                            },
                            force_qp: get("force_qp") == "true",
                            // A record from before it existed: none.
                            latency_s: get("latency_compensation_ms").parse::<f64>().unwrap_or(0.0)
                                * 1e-3,
                        },
                        daemon: None,
                    });
                }
                cmds.insert(m.sequence, serde_json::from_slice(&m.data).map_err(bad)?);
            }
            MODEL_TOPIC => {
                let msg: ModelMsg = serde_json::from_slice(&m.data).map_err(bad)?;
                models.insert(msg.model, msg.bundle);
            }
            SUPERVISOR_TOPIC => {
                if daemon.is_none()
                    && let Some(c) = m.channel.metadata.get("daemon_config")
                {
                    daemon = Some(daemon_config_of(c).map_err(bad)?);
                }
                journal.insert(m.sequence, serde_json::from_slice(&m.data).map_err(bad)?);
            }
            _ => {}
        }
    }
    let mut ticks = Vec::with_capacity(cmds.len());
    for (seq, c) in cmds {
        let (Some(s), Some(r)) = (states.remove(&seq), refs.remove(&seq)) else {
            continue;
        };
        ticks.push(RecordedTick {
            t: r.t,
            state: s.estimate(),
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
    let mut meta = meta.unwrap_or(RecordMeta {
        airframe: String::new(),
        bundle: String::new(),
        step: StepSettings::NET_ONLY,
        daemon: None,
    });
    meta.daemon = daemon;
    let mut journal_gap = None;
    let mut entries = Vec::with_capacity(journal.len());
    for (k, (seq, e)) in journal.into_iter().enumerate() {
        if seq != k as u32 {
            journal_gap = Some(k as u32);
            break;
        }
        entries.push(e);
    }
    Ok(Recording {
        meta,
        ticks,
        models,
        truncated,
        journal: entries,
        journal_gap,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_daemon_config_recorded_before_a_setting_existed_reads_it_as_off() {
        let now = serde_json::to_string(&DaemonConfig::default()).unwrap();
        let current = daemon_config_of(&now).unwrap();
        assert!(
            current.height_decoupling
                && current.tracking_preview
                && current.periodic_correction
                && current.integral_waits_first_period
                && current.trajectory_ramp_s > 0.0
        );
        for key in SETTINGS_ADDED_LATER {
            let mut old: serde_json::Value = serde_json::from_str(&now).unwrap();
            old.as_object_mut().unwrap().remove(key);
            let old = daemon_config_of(&old.to_string()).unwrap();
            // Only the missing key is off; everything else as it was.
            let mut restored = old.clone();
            match key {
                "height_decoupling" => {
                    assert!(!old.height_decoupling);
                    restored.height_decoupling = true;
                }
                "tracking_preview" => {
                    assert!(!old.tracking_preview);
                    restored.tracking_preview = true;
                }
                "periodic_correction" => {
                    assert!(!old.periodic_correction);
                    restored.periodic_correction = true;
                }
                "trajectory_ramp_s" => {
                    assert_eq!(old.trajectory_ramp_s, 0.0);
                    restored.trajectory_ramp_s = crate::daemon::LISSAJOUS_RAMP_S;
                }
                _ => {
                    assert!(!old.integral_waits_first_period);
                    restored.integral_waits_first_period = true;
                }
            }
            assert_eq!(restored, DaemonConfig::default(), "{key}");
        }
    }
}
