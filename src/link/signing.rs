//! MAVLink 2 message signing: who may talk to the vehicle link.
//!
//! The rules are the MAVLink guide's ("Message Signing"): a signed frame
//! carries the link id, a 48-bit timestamp in 10 µs units since
//! 2015-01-01 UTC, and the first 6 bytes of SHA-256 over the 32-byte secret
//! key, the frame from its start marker through the CRC, the link id and
//! the timestamp. PX4 v1.18's implementation is the reference for what the
//! two ends do around that:
//!
//! - The key file is PX4's `mavlink-signing-key.bin` (32 key bytes, then
//!   its stored timestamp as a little-endian `u64`, 40 bytes), or the bare
//!   32 bytes, or the key as 64 hex digits. It must be a regular file that
//!   neither group nor others can read or write (PX4 writes it 0600). An
//!   all-zero key is refused: PX4 takes it as "signing off".
//! - Every outgoing frame is signed. Timestamps of one sender never go
//!   backwards: each is at least one more than the last, at least the wall
//!   clock, and, across restarts, beyond a reservation kept in a timestamp
//!   file that is renewed before it runs out (the spec asks for the
//!   timestamp to be stored at least once a minute; a reservation ahead of
//!   what was sent survives a power cut too).
//! - A received frame is accepted when its signature matches and its
//!   timestamp is newer than the last one accepted on its stream (system,
//!   component, link id); the first frame of a stream may be at most one
//!   minute older than our own timestamp. Everything else is dropped and
//!   counted by reason ([`FrameError::Unsigned`], [`FrameError::BadSignature`],
//!   [`FrameError::Replay`], [`FrameError::TooManyStreams`]).
//! - Unsigned frames: the daemon accepts none ([`UnsignedPolicy::Refuse`]:
//!   PX4 signs everything it sends once a key is set, heartbeats included,
//!   and a spoofed heartbeat would end offboard control); the simulated
//!   vehicle accepts what PX4 accepts ([`UnsignedPolicy::Px4Allowlist`]:
//!   HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE, COLLISION).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use sha2::{Digest, Sha256};

use super::codec::FrameError;

/// Secret key length, bytes.
pub const KEY_LEN: usize = 32;
/// Bytes a signature adds to a frame: link id, timestamp (6), signature (6).
pub const SIGNATURE_LEN: usize = 13;
/// Timestamp units per second (10 µs each).
pub const TICKS_PER_S: u64 = 100_000;
/// Unix time of the signing epoch, 2015-01-01T00:00:00Z, s.
pub const EPOCH_UNIX_S: u64 = 1_420_070_400;
/// How far the first timestamp of a new stream may lag ours (the spec's
/// one minute), ticks.
pub const NEW_STREAM_WINDOW: u64 = 60 * TICKS_PER_S;
/// Streams remembered by one receiver; a frame opening one more is dropped.
pub const MAX_STREAMS: usize = 64;
/// How far ahead of the last timestamp sent the stored reservation lies,
/// ticks (60 s); it is renewed when less than half of it is left.
pub const RESERVATION: u64 = 60 * TICKS_PER_S;
/// Largest timestamp (48 bits).
const MAX_TIMESTAMP: u64 = (1 << 48) - 1;
/// PX4's key file: key, then the timestamp.
const PX4_KEY_FILE_LEN: usize = KEY_LEN + 8;

/// Messages PX4 v1.18 accepts unsigned while signing is on
/// (`MavlinkSignControl`'s allowlist): HEARTBEAT, RADIO_STATUS,
/// ADSB_VEHICLE, COLLISION.
pub const PX4_UNSIGNED_ALLOWLIST: [u32; 4] = [0, 109, 246, 247];

/// Why signing could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum SigningError {
    /// The key file cannot be read.
    #[error("signing key {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Group or others may read or write the key file.
    #[error(
        "signing key {path}: mode {mode:04o} lets group or others read or write it; \
         `chmod 600 {path}`"
    )]
    Permissions {
        /// The file.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// Not a key in any of the accepted layouts.
    #[error(
        "signing key {path}: {len} bytes is no key (32 bytes, PX4's 40-byte \
         mavlink-signing-key.bin, or 64 hex digits)"
    )]
    Format {
        /// The file.
        path: PathBuf,
        /// Its length, bytes.
        len: usize,
    },
    /// The all-zero key (PX4: signing off).
    #[error("signing key {path}: the key is all zeros (PX4 reads that as signing off)")]
    ZeroKey {
        /// The file.
        path: PathBuf,
    },
    /// The timestamp file cannot be read or written.
    #[error("signing timestamp {path}: {source}")]
    Timestamp {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The timestamp file holds no timestamp.
    #[error("signing timestamp {path}: {text:?} is not a timestamp (10 µs ticks since 2015)")]
    TimestampFormat {
        /// The file.
        path: PathBuf,
        /// What it holds (cut short).
        text: String,
    },
}

/// A 32-byte secret key. Its `Debug` does not print it.
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey([u8; KEY_LEN]);

impl std::fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SigningKey(..)")
    }
}

impl SigningKey {
    /// A key from its bytes.
    pub fn from_bytes(bytes: [u8; KEY_LEN]) -> Self {
        SigningKey(bytes)
    }

    /// Its bytes (to write a key file).
    pub fn as_bytes(&self) -> &[u8; KEY_LEN] {
        &self.0
    }

    /// Writes it as PX4's `mavlink-signing-key.bin` (the key, then
    /// `timestamp` as a little-endian `u64`), mode 0600; an existing file is
    /// not overwritten.
    pub fn save(&self, path: &Path, timestamp: u64) -> std::io::Result<()> {
        let mut open = std::fs::OpenOptions::new();
        open.write(true).create_new(true);
        #[cfg(unix)]
        std::os::unix::fs::OpenOptionsExt::mode(&mut open, 0o600);
        let mut f = open.open(path)?;
        f.write_all(&self.0)?;
        f.write_all(&timestamp.to_le_bytes())?;
        f.sync_all()
    }

    /// The key PX4's and pymavlink's tools derive from a passphrase:
    /// SHA-256 of its UTF-8 bytes.
    pub fn from_passphrase(passphrase: &str) -> Self {
        SigningKey(Sha256::digest(passphrase.as_bytes()).into())
    }

    /// Loads a key file; also returns the timestamp stored in PX4's layout
    /// (0 in the others).
    pub fn load(path: &Path) -> Result<(SigningKey, u64), SigningError> {
        let read = |source| SigningError::Read {
            path: path.to_path_buf(),
            source,
        };
        let bytes =
            crate::files::read_bounded(path, crate::files::TEXT_FILE_LIMIT).map_err(read)?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(path).map_err(read)?.permissions().mode() & 0o7777;
            if mode & 0o077 != 0 {
                return Err(SigningError::Permissions {
                    path: path.to_path_buf(),
                    mode,
                });
            }
        }
        Self::parse(&bytes, path)
    }

    /// Parses the bytes of a key file (`path` names it in errors).
    pub fn parse(bytes: &[u8], path: &Path) -> Result<(SigningKey, u64), SigningError> {
        let (key, stored) = match bytes.len() {
            KEY_LEN => (bytes[..].try_into().expect("length checked"), 0),
            PX4_KEY_FILE_LEN => (
                bytes[..KEY_LEN].try_into().expect("length checked"),
                u64::from_le_bytes(bytes[KEY_LEN..].try_into().expect("length checked")),
            ),
            _ => (
                parse_hex_key(bytes).ok_or(SigningError::Format {
                    path: path.to_path_buf(),
                    len: bytes.len(),
                })?,
                0,
            ),
        };
        if key == [0u8; KEY_LEN] {
            return Err(SigningError::ZeroKey {
                path: path.to_path_buf(),
            });
        }
        Ok((SigningKey(key), stored.min(MAX_TIMESTAMP)))
    }

    /// The 6-byte signature of `signed` (the frame through the link id and
    /// timestamp).
    pub fn signature(&self, signed: &[u8]) -> [u8; 6] {
        let mut h = Sha256::new();
        h.update(self.0);
        h.update(signed);
        let digest = h.finalize();
        digest[..6].try_into().expect("SHA-256 is 32 bytes")
    }
}

fn parse_hex_key(bytes: &[u8]) -> Option<[u8; KEY_LEN]> {
    let text = std::str::from_utf8(bytes).ok()?.trim();
    if text.len() != 2 * KEY_LEN {
        return None;
    }
    let mut key = [0u8; KEY_LEN];
    for (k, b) in key.iter_mut().enumerate() {
        *b = u8::from_str_radix(text.get(2 * k..2 * k + 2)?, 16).ok()?;
    }
    Some(key)
}

/// Now in signing ticks (10 µs since 2015-01-01 UTC); 0 before the epoch.
pub fn wall_ticks() -> u64 {
    let unix = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap_or_default();
    let since = unix.saturating_sub(std::time::Duration::from_secs(EPOCH_UNIX_S));
    (since.as_micros() / 10).min(MAX_TIMESTAMP as u128) as u64
}

/// Which unsigned frames a receiver takes while signing is on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UnsignedPolicy {
    /// None (the daemon).
    Refuse,
    /// PX4's allowlist, [`PX4_UNSIGNED_ALLOWLIST`] (the simulated vehicle).
    Px4Allowlist,
}

/// One end's signing state: key, link id, and the local timestamp shared by
/// its sender and its receiver. Cheap to clone (the clones share it).
#[derive(Clone, Debug)]
pub struct Signing {
    shared: Arc<Shared>,
}

#[derive(Debug)]
struct Shared {
    key: SigningKey,
    link_id: u8,
    /// The last timestamp sent or accepted.
    local: AtomicU64,
    store: Mutex<Store>,
}

#[derive(Debug)]
struct Store {
    path: Option<PathBuf>,
    /// Stored timestamps are beyond everything sent below this one.
    reserved: u64,
    failed: bool,
}

impl Signing {
    /// Signing with `key` on link `link_id`, starting beyond `floor` (the
    /// timestamp in PX4's key file), the wall clock, and the reservation in
    /// `timestamp_file` (created when missing; a fresh reservation is
    /// written before anything is signed).
    pub fn new(
        key: SigningKey,
        link_id: u8,
        timestamp_file: Option<&Path>,
        floor: u64,
    ) -> Result<Self, SigningError> {
        Self::starting_at(key, link_id, timestamp_file, floor.max(wall_ticks()))
    }

    /// [`Signing::new`] with the wall clock given (tests set it back).
    pub fn starting_at(
        key: SigningKey,
        link_id: u8,
        timestamp_file: Option<&Path>,
        now: u64,
    ) -> Result<Self, SigningError> {
        let mut start = now.min(MAX_TIMESTAMP);
        if let Some(path) = timestamp_file {
            start = start.max(read_timestamp(path)?);
            write_timestamp(path, start.saturating_add(RESERVATION)).map_err(|source| {
                SigningError::Timestamp {
                    path: path.to_path_buf(),
                    source,
                }
            })?;
        }
        Ok(Signing {
            shared: Arc::new(Shared {
                key,
                link_id,
                local: AtomicU64::new(start),
                store: Mutex::new(Store {
                    path: timestamp_file.map(Path::to_path_buf),
                    reserved: start.saturating_add(RESERVATION),
                    failed: false,
                }),
            }),
        })
    }

    /// The link id frames are signed with.
    pub fn link_id(&self) -> u8 {
        self.shared.link_id
    }

    /// The key.
    pub fn key(&self) -> &SigningKey {
        &self.shared.key
    }

    /// The last timestamp sent or accepted.
    pub fn timestamp(&self) -> u64 {
        self.shared.local.load(Ordering::Acquire)
    }

    /// The timestamp of the next frame sent: after the last one, and not
    /// behind `wall`. Renews the stored reservation when it runs low (a file
    /// write about every 30 s of signing).
    pub fn next_timestamp(&self, wall: u64) -> u64 {
        let prev = self
            .shared
            .local
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |t| {
                Some((t + 1).max(wall).min(MAX_TIMESTAMP))
            })
            .expect("the update always succeeds");
        let ts = (prev + 1).max(wall).min(MAX_TIMESTAMP);
        let mut store = self.shared.store.lock().unwrap_or_else(|p| p.into_inner());
        if ts + RESERVATION / 2 > store.reserved
            && let Some(path) = store.path.clone()
        {
            let reserve = ts.saturating_add(RESERVATION);
            match write_timestamp(&path, reserve) {
                Ok(()) => {
                    store.reserved = reserve;
                    store.failed = false;
                }
                Err(e) if !store.failed => {
                    store.failed = true;
                    tracing::error!(file = %path.display(), error = %e,
                        "cannot store the signing timestamp: a restart may reuse timestamps");
                }
                Err(_) => {}
            }
        }
        ts
    }

    /// A receiver with this key that takes unsigned frames by `policy`.
    pub fn verifier(&self, policy: UnsignedPolicy) -> Verifier {
        Verifier {
            signing: self.clone(),
            policy,
            streams: Vec::with_capacity(8),
        }
    }
}

fn read_timestamp(path: &Path) -> Result<u64, SigningError> {
    let text = match crate::files::read_bounded_string(path, crate::files::TEXT_FILE_LIMIT) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(source) => {
            return Err(SigningError::Timestamp {
                path: path.to_path_buf(),
                source,
            });
        }
    };
    text.trim()
        .parse::<u64>()
        .map(|t| t.min(MAX_TIMESTAMP))
        .map_err(|_| SigningError::TimestampFormat {
            path: path.to_path_buf(),
            text: text.chars().take(40).collect(),
        })
}

/// Writes `ts` to `path` through a temporary file renamed over it, synced,
/// so a power cut leaves the old reservation or the new one.
fn write_timestamp(path: &Path, ts: u64) -> std::io::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    {
        let mut f = std::fs::File::create(&tmp)?;
        writeln!(f, "{ts}")?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, path)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty())
        && let Ok(d) = std::fs::File::open(dir)
    {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Checks received frames: signature, replay, the unsigned policy.
#[derive(Debug)]
pub struct Verifier {
    signing: Signing,
    policy: UnsignedPolicy,
    /// (system, component, link id) → last timestamp accepted.
    streams: Vec<((u8, u8, u8), u64)>,
}

impl Verifier {
    /// Judges one whole, CRC-checked MAVLink 2 frame.
    pub fn check(&mut self, frame: &[u8]) -> Result<(), FrameError> {
        let msgid = u32::from_le_bytes([frame[7], frame[8], frame[9], 0]);
        if frame[2] & 0x01 == 0 {
            return match self.policy {
                UnsignedPolicy::Px4Allowlist if PX4_UNSIGNED_ALLOWLIST.contains(&msgid) => Ok(()),
                _ => Err(FrameError::Unsigned(msgid)),
            };
        }
        let n = frame.len();
        let expected = self.signing.key().signature(&frame[..n - 6]);
        // Compared without an early exit.
        let diff = expected
            .iter()
            .zip(&frame[n - 6..])
            .fold(0u8, |d, (a, b)| d | (a ^ b));
        if diff != 0 {
            return Err(FrameError::BadSignature(msgid));
        }
        let link = frame[n - SIGNATURE_LEN];
        let mut ts = [0u8; 8];
        ts[..6].copy_from_slice(&frame[n - 12..n - 6]);
        let ts = u64::from_le_bytes(ts);
        let stream = (frame[5], frame[6], link);
        match self.streams.iter_mut().find(|(s, _)| *s == stream) {
            Some((_, last)) => {
                if ts <= *last {
                    return Err(FrameError::Replay(msgid));
                }
                *last = ts;
            }
            None => {
                if ts.saturating_add(NEW_STREAM_WINDOW) < self.signing.timestamp() {
                    return Err(FrameError::Replay(msgid));
                }
                if self.streams.len() >= MAX_STREAMS {
                    return Err(FrameError::TooManyStreams(msgid));
                }
                self.streams.push((stream, ts));
            }
        }
        self.signing.shared.local.fetch_max(ts, Ordering::AcqRel);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("wp-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn key() -> SigningKey {
        SigningKey::from_passphrase("wrenchpilot test")
    }

    #[test]
    fn timestamps_never_go_backwards_across_a_restart_with_the_clock_set_back() {
        let dir = scratch("signing-ts");
        let file = dir.join("ts");
        let t0 = 400_000_000_000u64;
        let a = Signing::starting_at(key(), 1, Some(&file), t0).unwrap();
        let mut last = 0;
        // Long enough to renew the reservation several times.
        for k in 0..200u64 {
            let ts = a.next_timestamp(t0 + k * TICKS_PER_S);
            assert!(ts > last);
            last = ts;
        }
        drop(a);
        // A restart with the wall clock an hour behind.
        let b = Signing::starting_at(key(), 1, Some(&file), t0 - 3600 * TICKS_PER_S).unwrap();
        let first = b.next_timestamp(t0 - 3600 * TICKS_PER_S);
        assert!(first > last, "{first} after {last}");
        // Without a file the clock is the only floor.
        let c = Signing::starting_at(key(), 1, None, 5).unwrap();
        assert_eq!(c.next_timestamp(0), 6);
        assert_eq!(c.next_timestamp(100), 100);
    }

    #[test]
    fn key_files_in_every_layout_load_and_bad_ones_say_why() {
        use std::os::unix::fs::PermissionsExt;
        let dir = scratch("signing-key");
        let write = |name: &str, bytes: &[u8], mode: u32| {
            let p = dir.join(name);
            std::fs::write(&p, bytes).unwrap();
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
            p
        };
        let raw: [u8; 32] = std::array::from_fn(|k| k as u8 + 1);
        let (k, ts) = SigningKey::load(&write("raw", &raw, 0o600)).unwrap();
        assert_eq!((k, ts), (SigningKey(raw), 0));
        let mut px4 = raw.to_vec();
        px4.extend_from_slice(&1234u64.to_le_bytes());
        assert_eq!(
            SigningKey::load(&write("px4", &px4, 0o400)).unwrap().1,
            1234
        );
        let hex: String = raw.iter().map(|b| format!("{b:02x}")).collect();
        let (k, _) = SigningKey::load(&write("hex", format!("{hex}\n").as_bytes(), 0o600)).unwrap();
        assert_eq!(k, SigningKey(raw));
        let e = SigningKey::load(&write("open", &raw, 0o644)).unwrap_err();
        assert!(e.to_string().contains("mode 0644"), "{e}");
        let e = SigningKey::load(&write("short", &raw[..20], 0o600)).unwrap_err();
        assert!(e.to_string().contains("20 bytes"), "{e}");
        let e = SigningKey::load(&write("zero", &[0; 32], 0o600)).unwrap_err();
        assert!(e.to_string().contains("all zeros"), "{e}");
        assert!(SigningKey::load(Path::new("/dev/zero")).is_err());
        let ts = write("ts", b"not a number\n", 0o600);
        let e = Signing::new(SigningKey(raw), 0, Some(&ts), 0).unwrap_err();
        assert!(e.to_string().contains("not a timestamp"), "{e}");
    }

    #[test]
    fn the_signature_is_the_spec_hash_of_key_frame_link_and_timestamp() {
        // An independent composition of the spec's formula:
        // sha256(key ‖ header ‖ payload ‖ crc ‖ link id ‖ timestamp)[..6].
        let key = SigningKey::from_bytes([7; 32]);
        let signed: Vec<u8> = (0u8..40).collect();
        let mut whole = vec![7u8; 32];
        whole.extend_from_slice(&signed);
        let digest = Sha256::digest(&whole);
        assert_eq!(key.signature(&signed), digest[..6]);
        // The passphrase key of pymavlink/MAVProxy: sha256(passphrase).
        assert_eq!(
            SigningKey::from_passphrase("abc").0[..4],
            [0xba, 0x78, 0x16, 0xbf]
        );
    }

    use crate::link::codec::{Encoder, decode_datagram};
    use crate::link::messages::{arm, onboard_heartbeat};

    fn judge(v: &mut Verifier, bytes: &[u8]) -> Result<(), FrameError> {
        let mut out = None;
        decode_datagram(bytes, Some(v), |r| out = Some(r.map(|_| ())));
        out.expect("one frame")
    }

    #[test]
    fn good_frames_pass_and_unsigned_forged_tampered_and_replayed_ones_do_not() {
        let t0 = 400_000_000_000u64;
        let ours = Signing::starting_at(key(), 1, None, t0).unwrap();
        let theirs = Signing::starting_at(key(), 3, None, t0).unwrap();
        let mut v = ours.verifier(UnsignedPolicy::Refuse);
        let mut sender = Encoder::signed(1, 1, theirs.clone());
        let a = sender.encode(&arm((1, 191), true)).to_vec();
        let b = sender.encode(&arm((1, 191), true)).to_vec();
        assert_eq!(a.len(), 10 + a[1] as usize + 2 + SIGNATURE_LEN);
        assert_eq!(judge(&mut v, &a), Ok(()));
        assert_eq!(judge(&mut v, &b), Ok(()));
        // The same frames again, in or out of order: replays.
        assert_eq!(judge(&mut v, &b), Err(FrameError::Replay(76)));
        assert_eq!(judge(&mut v, &a), Err(FrameError::Replay(76)));
        // Our timestamp follows what was accepted.
        assert!(ours.timestamp() >= theirs.timestamp());
        // Unsigned: refused by the daemon's policy; PX4's allowlist takes a
        // heartbeat but not a command.
        let mut plain = Encoder::new(1, 1);
        let hb = plain.encode(&onboard_heartbeat()).to_vec();
        let cmd = plain.encode(&arm((1, 191), false)).to_vec();
        assert_eq!(judge(&mut v, &hb), Err(FrameError::Unsigned(0)));
        let mut px4 = ours.verifier(UnsignedPolicy::Px4Allowlist);
        assert_eq!(judge(&mut px4, &hb), Ok(()));
        assert_eq!(judge(&mut px4, &cmd), Err(FrameError::Unsigned(76)));
        // Another key.
        let other = Signing::starting_at(SigningKey::from_passphrase("x"), 3, None, t0).unwrap();
        let forged = Encoder::signed(1, 1, other)
            .encode(&arm((1, 191), false))
            .to_vec();
        assert_eq!(judge(&mut v, &forged), Err(FrameError::BadSignature(76)));
        // A good frame with a changed payload byte and a CRC made good.
        let mut t = sender.encode(&arm((1, 191), false)).to_vec();
        t[10] ^= 1;
        let n = 10 + t[1] as usize;
        let crc = mavlink::calculate_crc(&t[1..n], {
            use mavlink::Message;
            mavlink::dialects::common::MavMessage::extra_crc(76)
        });
        t[n..n + 2].copy_from_slice(&crc.to_le_bytes());
        assert_eq!(judge(&mut v, &t), Err(FrameError::BadSignature(76)));
        // A changed timestamp (to get past the replay check) breaks the
        // signature too.
        let mut late = a.clone();
        late[n + 3] = late[n + 3].wrapping_add(1);
        assert_eq!(judge(&mut v, &late), Err(FrameError::BadSignature(76)));
    }

    #[test]
    fn after_a_restart_replays_older_than_the_window_are_refused() {
        // Ahead of the wall clock, so the sender's timestamps are t0 + 1, …
        let t0 = wall_ticks() + 10_000 * TICKS_PER_S;
        let theirs = Signing::starting_at(key(), 3, None, t0).unwrap();
        let captured = Encoder::signed(1, 1, theirs)
            .encode(&arm((1, 191), false))
            .to_vec();
        // A receiver that restarted 30 s later has no stream table: the
        // spec's window lets the frame through once, then never again.
        let soon = Signing::starting_at(key(), 1, None, t0 + 30 * TICKS_PER_S).unwrap();
        let mut v = soon.verifier(UnsignedPolicy::Refuse);
        assert_eq!(judge(&mut v, &captured), Ok(()));
        assert_eq!(judge(&mut v, &captured), Err(FrameError::Replay(76)));
        // Two minutes later it is too old to open a stream.
        let late = Signing::starting_at(key(), 1, None, t0 + 120 * TICKS_PER_S).unwrap();
        let mut v = late.verifier(UnsignedPolicy::Refuse);
        assert_eq!(judge(&mut v, &captured), Err(FrameError::Replay(76)));
    }

    #[test]
    fn the_stream_table_is_bounded() {
        let t0 = 400_000_000_000u64;
        let ours = Signing::starting_at(key(), 1, None, t0).unwrap();
        let mut v = ours.verifier(UnsignedPolicy::Refuse);
        let theirs = Signing::starting_at(key(), 3, None, t0).unwrap();
        for k in 0..MAX_STREAMS {
            let f = Encoder::signed(k as u8 + 1, 1, theirs.clone())
                .encode(&onboard_heartbeat())
                .to_vec();
            assert_eq!(judge(&mut v, &f), Ok(()), "stream {k}");
        }
        let f = Encoder::signed(250, 1, theirs)
            .encode(&onboard_heartbeat())
            .to_vec();
        assert_eq!(judge(&mut v, &f), Err(FrameError::TooManyStreams(0)));
    }

    fn unhex(s: &str) -> Vec<u8> {
        (0..s.len() / 2)
            .map(|k| u8::from_str_radix(&s[2 * k..2 * k + 2], 16).unwrap())
            .collect()
    }

    #[test]
    fn frames_signed_by_pymavlink_verify() {
        // Known answers from an independent implementation: pymavlink
        // 2.4.50, key sha256("wrenchpilot test"), link id 5, timestamps
        // 400000000000 and …001; a COMMAND_LONG (arm) from 1/1 and a
        // HEARTBEAT.
        let frames = [
            "fd2001000001014c00000000803f00000000000000000000000000000000000000000000\
             0000900101bf92cd0500a0db215d00a3514da47469",
            "fd09010000010100000000000000120800000390490501a0db215d00be3054260c9d",
        ];
        let ours = Signing::starting_at(key(), 1, None, 400_000_000_000).unwrap();
        let mut v = ours.verifier(UnsignedPolicy::Refuse);
        for hex in frames {
            let f = unhex(&hex.replace(char::is_whitespace, ""));
            let n = f.len();
            assert_eq!(key().signature(&f[..n - 6]), f[n - 6..]);
            let mut bad = f.clone();
            bad[n - 1] ^= 0x80;
            assert!(matches!(
                judge(&mut v, &bad),
                Err(FrameError::BadSignature(_))
            ));
            assert_eq!(judge(&mut v, &f), Ok(()));
        }
        assert_eq!(ours.timestamp(), 400_000_000_001);
    }
}
