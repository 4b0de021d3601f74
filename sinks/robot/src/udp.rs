//! The robot link over UDP: commands out as datagrams ([`crate::wire`]) to a robot bridge
//! (or `stellar sim-g1`), the joint state back from it.

use std::net::{ToSocketAddrs, UdpSocket};
use std::time::{Duration, Instant};

use crate::embodiment::Embodiment;
use crate::error::{Error, Result};
use crate::robot::{Robot, RobotObservation};
use crate::transport::{CommandTransport, JointCommand};
use crate::wire::{HELLO_TOPIC, MAX_DATAGRAM, StateLayout, command_datagram, encode_datagram};

/// How long the first observation of an episode is waited for.
const HELLO_WAIT: Duration = Duration::from_secs(2);

/// A robot behind a UDP bridge.
#[derive(Debug)]
pub struct UdpRobot {
    socket: UdpSocket,
    peer: String,
    layout: StateLayout,
    buf: Vec<u8>,
}

impl UdpRobot {
    /// Connects to the bridge at `addr` (`host:port`) for `embodiment`.
    pub fn connect(addr: &str, embodiment: &Embodiment) -> Result<Self> {
        let err = |what: &str, e: std::io::Error| Error::Transport(format!("{addr}: {what}: {e}"));
        let peer = addr
            .to_socket_addrs()
            .map_err(|e| err("resolving", e))?
            .next()
            .ok_or_else(|| Error::Transport(format!("{addr}: no address")))?;
        let local = if peer.is_ipv4() {
            "0.0.0.0:0"
        } else {
            "[::]:0"
        };
        let socket = UdpSocket::bind(local).map_err(|e| err("binding", e))?;
        socket.connect(peer).map_err(|e| err("connecting", e))?;
        socket
            .set_nonblocking(true)
            .map_err(|e| err("non-blocking", e))?;
        Ok(Self {
            socket,
            peer: addr.to_string(),
            layout: StateLayout::of(embodiment),
            buf: vec![0u8; MAX_DATAGRAM],
        })
    }

    fn send_bytes(&mut self, bytes: &[u8]) -> Result<()> {
        match self.socket.send(bytes) {
            Ok(_) => Ok(()),
            // Nothing listens (yet): the datagram is lost, as on any UDP link; the watchdog
            // sees the silence.
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => Ok(()),
            Err(e) => Err(Error::Transport(format!("{}: send: {e}", self.peer))),
        }
    }
}

impl CommandTransport for UdpRobot {
    fn send(&mut self, command: &JointCommand) -> Result<()> {
        let bytes = command_datagram(command)?;
        self.send_bytes(&bytes)
    }

    fn finish(&mut self) -> Result<()> {
        Ok(())
    }
}

impl Robot for UdpRobot {
    fn start_episode(&mut self, _seed: u64) -> Result<Option<RobotObservation>> {
        let hello = encode_datagram(HELLO_TOPIC, &[])?;
        let start = Instant::now();
        while start.elapsed() < HELLO_WAIT {
            self.send_bytes(&hello)?;
            std::thread::sleep(Duration::from_millis(20));
            if let Some(o) = self.poll()? {
                return Ok(Some(o));
            }
        }
        Ok(None)
    }

    fn poll(&mut self) -> Result<Option<RobotObservation>> {
        let mut newest = None;
        loop {
            match self.socket.recv(&mut self.buf) {
                Ok(n) => {
                    // A bad state ends the drain: the deployment stops on it, so the ones
                    // behind it do not matter.
                    if let Some(o) = self.layout.observation(&self.buf[..n])? {
                        newest = Some(o);
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock
                            | std::io::ErrorKind::ConnectionRefused
                            | std::io::ErrorKind::Interrupted
                    ) =>
                {
                    return Ok(newest);
                }
                Err(e) => return Err(Error::Transport(format!("{}: receive: {e}", self.peer))),
            }
        }
    }

    fn state_names(&self) -> Vec<String> {
        self.layout.names().to_vec()
    }
}
