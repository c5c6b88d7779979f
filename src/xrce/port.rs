//! XRCE messages on a transport: one message per UDP datagram, or framed
//! on a serial line (`docs/xrce_wire.md` §1–§2). The one piece of the XRCE
//! module that does I/O; the daemon's agent and the plant's client both
//! move their bytes through it.

use std::collections::VecDeque;
use std::io;
use std::net::SocketAddr;
use std::sync::Arc;

use tokio::net::UdpSocket;

use crate::link::{SerialBytes, open_serial_bytes};

use super::framing::{FrameDecoder, FramingDrops, encode_frame};

/// Where XRCE messages go and come from.
pub enum XrcePort {
    /// UDP: replies go to the last sender (or the connected peer).
    Udp {
        /// The socket (shared with the port's [`XrceSender`]s).
        socket: Arc<UdpSocket>,
        /// Who sent the last message.
        peer: Option<SocketAddr>,
    },
    /// A serial line with XRCE's framing.
    Serial {
        /// The device's byte streams.
        bytes: SerialBytes,
        /// Frames out of the bytes.
        decoder: FrameDecoder,
        /// Messages decoded and not yet taken.
        ready: VecDeque<Vec<u8>>,
        /// Our address.
        local: u8,
        /// The other end's.
        remote: u8,
    },
}

/// The sending half of an [`XrcePort`], for a task other than the one
/// that receives (the daemon's motor sink sends its setpoints itself).
#[derive(Clone, Debug)]
pub enum XrceSender {
    /// The port's UDP socket.
    Udp(Arc<UdpSocket>),
    /// The serial line's writer and the frame addresses.
    Serial {
        /// The writer thread's queue.
        writer: std::sync::mpsc::Sender<Vec<u8>>,
        /// Our address.
        local: u8,
        /// The other end's.
        remote: u8,
    },
}

impl XrceSender {
    /// Sends one message without waiting (UDP: to `to`; nowhere without
    /// one); a full socket buffer is an error (`WouldBlock`).
    pub fn try_send(&self, message: &[u8], to: Option<SocketAddr>) -> io::Result<()> {
        match self {
            XrceSender::Udp(socket) => match to {
                Some(p) => socket.try_send_to(message, p).map(|_| ()),
                None => Ok(()),
            },
            XrceSender::Serial {
                writer,
                local,
                remote,
            } => {
                let mut frame = Vec::with_capacity(message.len() + 16);
                encode_frame(*local, *remote, message, &mut frame);
                writer
                    .send(frame)
                    .map_err(|_| io::Error::other("the serial writer stopped"))
            }
        }
    }

    /// Sends one message (UDP: to `to`; nowhere without one).
    pub async fn send(&self, message: &[u8], to: Option<SocketAddr>) -> io::Result<()> {
        match self {
            XrceSender::Udp(socket) => match to {
                Some(p) => socket.send_to(message, p).await.map(|_| ()),
                None => Ok(()),
            },
            // The writer thread's queue never waits.
            XrceSender::Serial { .. } => self.try_send(message, to),
        }
    }
}

impl XrcePort {
    /// UDP on `socket`, replying to `peer` until a message arrives.
    pub fn udp(socket: UdpSocket, peer: Option<SocketAddr>) -> Self {
        XrcePort::Udp {
            socket: Arc::new(socket),
            peer,
        }
    }

    /// A sender on the same transport.
    pub fn sender(&self) -> XrceSender {
        match self {
            XrcePort::Udp { socket, .. } => XrceSender::Udp(socket.clone()),
            XrcePort::Serial {
                bytes,
                local,
                remote,
                ..
            } => XrceSender::Serial {
                writer: bytes.writer.clone(),
                local: *local,
                remote: *remote,
            },
        }
    }

    /// A serial line on `device` at `baud`, we being `local` and the other
    /// end `remote` (the agent is 0, PX4 1).
    pub fn serial(device: &str, baud: u32, local: u8, remote: u8) -> io::Result<Self> {
        Ok(XrcePort::Serial {
            bytes: open_serial_bytes(device, baud)?,
            decoder: FrameDecoder::new(u16::MAX as usize),
            ready: VecDeque::new(),
            local,
            remote,
        })
    }

    /// The next message into `buf` (its length) and who sent it (`None`
    /// on a serial line); a longer one is cut to `buf`. Cancel-safe: what
    /// arrived stays queued.
    pub async fn recv(&mut self, buf: &mut [u8]) -> io::Result<(usize, Option<SocketAddr>)> {
        match self {
            XrcePort::Udp { socket, peer } => {
                let (n, from) = socket.recv_from(buf).await?;
                *peer = Some(from);
                Ok((n, Some(from)))
            }
            XrcePort::Serial {
                bytes,
                decoder,
                ready,
                local,
                ..
            } => loop {
                if let Some(m) = ready.pop_front() {
                    let n = m.len().min(buf.len());
                    buf[..n].copy_from_slice(&m[..n]);
                    return Ok((n, None));
                }
                let chunk = bytes
                    .chunks
                    .recv()
                    .await
                    .ok_or_else(|| io::Error::other("the serial reader stopped"))??;
                let me = *local;
                decoder.feed(&chunk, |f| {
                    if f.destination == me {
                        ready.push_back(f.payload);
                    }
                });
            },
        }
    }

    /// Sends one message (UDP: to `to`, else to the last sender).
    pub async fn send(&mut self, message: &[u8], to: Option<SocketAddr>) -> io::Result<()> {
        let to = match self {
            XrcePort::Udp { peer, .. } => to.or(*peer),
            XrcePort::Serial { .. } => None,
        };
        self.sender().send(message, to).await
    }

    /// What the serial framing dropped (none on UDP).
    pub fn framing_drops(&self) -> FramingDrops {
        match self {
            XrcePort::Serial { decoder, .. } => decoder.drops(),
            XrcePort::Udp { .. } => FramingDrops::default(),
        }
    }
}
