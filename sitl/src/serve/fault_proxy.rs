//! A loopback UDP proxy that damages the link between the daemon and the
//! vehicle, in both directions: drops, delays with jitter (which reorders),
//! duplicates, corrupts bytes, and blacks the link out over a window. The
//! vehicle sends to the proxy; the proxy forwards to the daemon from its
//! own port, and the daemon's replies go back the same way. Seeded, so a
//! fault pattern is reproducible (up to the scheduler's timing).

use std::collections::BinaryHeap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use tokio::net::UdpSocket;
use tokio::sync::watch;
use tokio::time::Instant;

use super::attacker::{Attacker, Injected};

/// What the proxy does to each datagram (each direction alike).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkFaults {
    /// Probability a datagram is dropped.
    pub drop: f64,
    /// Fixed delay, ms.
    pub delay_ms: f64,
    /// Extra delay uniform in [0, jitter], ms (reorders datagrams).
    pub jitter_ms: f64,
    /// Probability a datagram is sent twice.
    pub duplicate: f64,
    /// Probability one byte of a datagram is flipped.
    pub corrupt: f64,
    /// Every datagram is dropped from this wall time after the proxy
    /// starts, s, …
    pub blackout_from_s: Option<f64>,
    /// … until this one, s (`None`: for good).
    pub blackout_until_s: Option<f64>,
    /// Seed of the fault draws.
    pub seed: u64,
    /// An [`Attacker`] rides on the proxy, injecting unsigned, forged,
    /// tampered and replayed frames both ways (not subject to the faults).
    pub attack: bool,
}

impl Default for LinkFaults {
    fn default() -> Self {
        LinkFaults {
            drop: 0.0,
            delay_ms: 0.0,
            jitter_ms: 0.0,
            duplicate: 0.0,
            corrupt: 0.0,
            blackout_from_s: None,
            blackout_until_s: None,
            seed: 7,
            attack: false,
        }
    }
}

/// What the proxy did, per direction (to the daemon, to the vehicle).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ProxyCounts {
    /// Datagrams received.
    pub received: u64,
    /// Dropped (by chance or in a blackout).
    pub dropped: u64,
    /// Sent twice.
    pub duplicated: u64,
    /// With a flipped byte.
    pub corrupted: u64,
    /// Frames the attacker injected.
    pub injected: Injected,
}

/// The running proxy.
pub struct FaultProxy {
    /// Where the vehicle sends (the daemon's address as the vehicle sees it).
    pub vehicle_side: SocketAddr,
    counts: Arc<Mutex<[ProxyCounts; 2]>>,
    stop: watch::Sender<bool>,
    task: tokio::task::JoinHandle<()>,
}

struct Pending {
    due: Instant,
    seq: u64,
    to_daemon: bool,
    bytes: Vec<u8>,
}

impl PartialEq for Pending {
    fn eq(&self, o: &Self) -> bool {
        (self.due, self.seq) == (o.due, o.seq)
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Pending {
    // Earliest first in a max-heap.
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        (o.due, o.seq).cmp(&(self.due, self.seq))
    }
}

impl FaultProxy {
    /// Starts a proxy to the daemon listening at `daemon`.
    pub async fn start(daemon: SocketAddr, faults: LinkFaults) -> std::io::Result<Self> {
        let from_vehicle = Arc::new(UdpSocket::bind("127.0.0.1:0").await?);
        let to_daemon = Arc::new(UdpSocket::bind("127.0.0.1:0").await?);
        let vehicle_side = from_vehicle.local_addr()?;
        let counts = Arc::new(Mutex::new([ProxyCounts::default(); 2]));
        let (stop, mut stopped) = watch::channel(false);
        let c = counts.clone();
        let task = tokio::spawn(async move {
            let start = Instant::now();
            let mut rng = StdRng::seed_from_u64(faults.seed);
            let mut vehicle: Option<SocketAddr> = None;
            let mut queue: BinaryHeap<Pending> = BinaryHeap::new();
            let mut seq = 0u64;
            let mut attacker = faults.attack.then(Attacker::new);
            let (mut a, mut b) = (vec![0u8; 65536], vec![0u8; 65536]);
            loop {
                let next_due = queue.peek().map(|p| p.due);
                tokio::select! {
                    _ = stopped.changed() => return,
                    _ = async {
                        match next_due {
                            Some(t) => tokio::time::sleep_until(t).await,
                            None => std::future::pending().await,
                        }
                    } => {
                        let now = Instant::now();
                        while queue.peek().is_some_and(|p| p.due <= now) {
                            let p = queue.pop().expect("peeked");
                            if p.to_daemon {
                                let _ = to_daemon.send_to(&p.bytes, daemon).await;
                            } else if let Some(v) = vehicle {
                                let _ = from_vehicle.send_to(&p.bytes, v).await;
                            }
                        }
                    }
                    r = from_vehicle.recv_from(&mut a) => {
                        let Ok((n, from)) = r else { continue };
                        vehicle = Some(from);
                        let bytes = a[..n].to_vec();
                        inject(attacker.as_mut(), &mut queue, &mut seq, true, &bytes, &c);
                        schedule(&mut queue, &mut seq, &mut rng, &faults, start, true, bytes, &c);
                    }
                    r = to_daemon.recv_from(&mut b) => {
                        let Ok((n, _)) = r else { continue };
                        let bytes = b[..n].to_vec();
                        inject(attacker.as_mut(), &mut queue, &mut seq, false, &bytes, &c);
                        schedule(&mut queue, &mut seq, &mut rng, &faults, start, false, bytes, &c);
                    }
                }
            }
        });
        Ok(FaultProxy {
            vehicle_side,
            counts,
            stop,
            task,
        })
    }

    /// What it did so far: (to the daemon, to the vehicle).
    pub fn counts(&self) -> [ProxyCounts; 2] {
        *self.counts.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Stops it.
    pub async fn stop(self) -> [ProxyCounts; 2] {
        let _ = self.stop.send(true);
        let counts = self.counts.clone();
        let _ = self.task.await;
        *counts.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// Queues what the attacker makes of a passing datagram, at once (before
/// the datagram itself when that is delayed).
fn inject(
    attacker: Option<&mut Attacker>,
    queue: &mut BinaryHeap<Pending>,
    seq: &mut u64,
    to_daemon: bool,
    bytes: &[u8],
    counts: &Mutex<[ProxyCounts; 2]>,
) {
    let Some(attacker) = attacker else { return };
    let now = Instant::now();
    for bytes in attacker.on_datagram(to_daemon, bytes, now.into_std()) {
        *seq += 1;
        queue.push(Pending {
            due: now,
            seq: *seq,
            to_daemon,
            bytes,
        });
    }
    let k = usize::from(!to_daemon);
    counts.lock().unwrap_or_else(|p| p.into_inner())[k].injected = attacker.injected[k];
}

#[allow(clippy::too_many_arguments)]
fn schedule(
    queue: &mut BinaryHeap<Pending>,
    seq: &mut u64,
    rng: &mut StdRng,
    f: &LinkFaults,
    start: Instant,
    to_daemon: bool,
    mut bytes: Vec<u8>,
    counts: &Mutex<[ProxyCounts; 2]>,
) {
    let mut c = counts.lock().unwrap_or_else(|p| p.into_inner());
    let c = &mut c[usize::from(!to_daemon)];
    c.received += 1;
    let t = start.elapsed().as_secs_f64();
    let blackout = f.blackout_from_s.is_some_and(|from| t >= from)
        && f.blackout_until_s.is_none_or(|until| t < until);
    if blackout || rng.random_bool(f.drop.clamp(0.0, 1.0)) {
        c.dropped += 1;
        return;
    }
    if !bytes.is_empty() && rng.random_bool(f.corrupt.clamp(0.0, 1.0)) {
        let k = rng.random_range(0..bytes.len());
        bytes[k] ^= 1 << rng.random_range(0..8);
        c.corrupted += 1;
    }
    let copies = if rng.random_bool(f.duplicate.clamp(0.0, 1.0)) {
        c.duplicated += 1;
        2
    } else {
        1
    };
    for _ in 0..copies {
        let ms = f.delay_ms + f.jitter_ms * rng.random::<f64>();
        *seq += 1;
        queue.push(Pending {
            due: Instant::now() + Duration::from_secs_f64(ms.max(0.0) * 1e-3),
            seq: *seq,
            to_daemon,
            bytes: bytes.clone(),
        });
    }
}
