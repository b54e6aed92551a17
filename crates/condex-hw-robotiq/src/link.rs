//! The Modbus RTU link to the gripper: a serial port at 115200 8N1 (a USB-RS485 adapter), or
//! the same RTU frames over TCP (`tcp://HOST:PORT`: a serial-to-Ethernet gateway, a robot
//! controller's RS485 tunnel, or the gripper model of the tests), through `tokio-modbus`.
//! Every transaction has a deadline; a missing answer, an answer that does not decode (a CRC
//! error), an exception and a closed link are told apart in [`LinkError`].

use crate::registers::{COMMAND_ADDRESS, Command, REGISTER_COUNT, STATUS_ADDRESS, Status};
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::task::{Context, Poll};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio_modbus::client::{Reader, Writer};
use tokio_modbus::prelude::Slave;

/// The serial line's speed (the gripper's factory setting).
pub const BAUD_RATE: u32 = 115_200;

/// Where the gripper is reached.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Port {
    /// A serial device (`/dev/ttyUSB0`).
    Serial(String),
    /// RTU frames over TCP, `HOST:PORT`.
    Tcp(String),
}

impl std::str::FromStr for Port {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        if let Some(addr) = s.strip_prefix("tcp://") {
            if addr.rsplit_once(':').is_none_or(|(host, port)| host.is_empty() || port.parse::<u16>().is_err()) {
                return Err(format!("{s:?}: write a TCP port as tcp://HOST:PORT (port 1 to 65535)"));
            }
            return Ok(Port::Tcp(addr.to_owned()));
        }
        if s.starts_with('/') || s.starts_with("COM") {
            return Ok(Port::Serial(s.to_owned()));
        }
        Err(format!("{s:?} is neither a serial device (/dev/ttyUSB0) nor tcp://HOST:PORT"))
    }
}

impl std::fmt::Display for Port {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Port::Serial(p) => f.write_str(p),
            Port::Tcp(a) => write!(f, "tcp://{a}"),
        }
    }
}

/// A failed transaction or connection.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("cannot open {port}: {why}")]
    Open { port: String, why: String },
    #[error(
        "no answer from slave {slave} within {timeout_ms} ms: check the gripper's 24 V supply, the RS485 wiring, the baud rate (115200 8N1) and the slave id"
    )]
    NoAnswer { slave: u8, timeout_ms: u64 },
    #[error(
        "{bytes} bytes came back from slave {slave} but no valid frame (a CRC error): check the RS485 wiring, its termination and the baud rate (115200 8N1)"
    )]
    Garbled { slave: u8, bytes: u64 },
    #[error("slave {slave} answered with Modbus exception {exception}")]
    Exception { slave: u8, exception: String },
    #[error("the link closed: {0}")]
    Closed(std::io::Error),
    /// An answer that belongs to another request (a late answer to one that timed out).
    #[error("an answer that does not belong to the request (a late answer?): {0}")]
    Mismatch(String),
    #[error("Modbus protocol error: {0}")]
    Protocol(String),
}

impl LinkError {
    /// A failure that a retry on a fresh link may clear (noise on the line, a late answer), as
    /// against a link that is gone.
    pub fn transient(&self) -> bool {
        matches!(self, LinkError::NoAnswer { .. } | LinkError::Garbled { .. } | LinkError::Mismatch(_))
    }
}

/// A transport that counts the bytes it reads, so that a timeout tells "nothing came" from
/// "something came that did not decode".
struct Counted<T> {
    inner: T,
    read: Arc<AtomicU64>,
}

impl<T: AsyncRead + Unpin> AsyncRead for Counted<T> {
    fn poll_read(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &mut ReadBuf<'_>) -> Poll<std::io::Result<()>> {
        let before = buf.filled().len();
        let r = Pin::new(&mut self.inner).poll_read(cx, buf);
        let n = (buf.filled().len() - before) as u64;
        self.read.fetch_add(n, Ordering::Relaxed);
        r
    }
}

impl<T: AsyncWrite + Unpin> AsyncWrite for Counted<T> {
    fn poll_write(mut self: Pin<&mut Self>, cx: &mut Context<'_>, buf: &[u8]) -> Poll<std::io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write(cx, buf)
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}

/// An open RTU link to one slave. After a failed transaction, open a new one
/// ([`Link::reopen`]): an answer that comes after its deadline would otherwise be read as the
/// answer to the next request.
pub struct Link {
    ctx: tokio_modbus::client::Context,
    read_bytes: Arc<AtomicU64>,
    port: Port,
    slave: u8,
    timeout: Duration,
}

impl Link {
    /// Opens the port (a serial device exclusively, so a second program cannot share it).
    pub async fn open(port: &Port, slave: u8, timeout: Duration) -> Result<Link, LinkError> {
        let read_bytes = Arc::new(AtomicU64::new(0));
        let ctx = match port {
            Port::Tcp(addr) => {
                let stream = match tokio::time::timeout(timeout.max(Duration::from_secs(2)), tokio::net::TcpStream::connect(addr)).await {
                    Ok(Ok(s)) => s,
                    Ok(Err(e)) => {
                        return Err(LinkError::Open {
                            port: port.to_string(),
                            why: format!("{e}: is the gateway (or the gripper model) listening?"),
                        });
                    }
                    Err(_) => return Err(LinkError::Open { port: port.to_string(), why: "the TCP connection timed out".into() }),
                };
                stream.set_nodelay(true).map_err(|e| LinkError::Open { port: port.to_string(), why: e.to_string() })?;
                tokio_modbus::client::rtu::attach_slave(Counted { inner: stream, read: read_bytes.clone() }, Slave(slave))
            }
            Port::Serial(path) => {
                let builder = tokio_serial::new(path, BAUD_RATE)
                    .data_bits(tokio_serial::DataBits::Eight)
                    .parity(tokio_serial::Parity::None)
                    .stop_bits(tokio_serial::StopBits::One)
                    .flow_control(tokio_serial::FlowControl::None);
                let serial = tokio_serial::SerialStream::open(&builder)
                    .map_err(|e| LinkError::Open { port: path.clone(), why: serial_advice(path, &e) })?;
                // Bytes left from before (a late answer to a request of an earlier link) must not
                // be read as an answer.
                tokio_serial::SerialPort::clear(&serial, tokio_serial::ClearBuffer::Input)
                    .map_err(|e| LinkError::Open { port: path.clone(), why: e.to_string() })?;
                tokio_modbus::client::rtu::attach_slave(Counted { inner: serial, read: read_bytes.clone() }, Slave(slave))
            }
        };
        Ok(Link { ctx, read_bytes, port: port.clone(), slave, timeout })
    }

    /// Closes this link, lets a late answer arrive and go with it, and opens a new one (a serial
    /// port, whose driver may keep bytes across opens, has its input cleared).
    pub async fn reopen(self) -> Result<Link, LinkError> {
        let (port, slave, timeout) = (self.port.clone(), self.slave, self.timeout);
        drop(self);
        tokio::time::sleep(Duration::from_millis(20)).await;
        let link = Link::open(&port, slave, timeout).await?;
        Ok(link)
    }

    /// Reads the three status registers (function 4).
    pub async fn read_status(&mut self) -> Result<Status, LinkError> {
        let timeout = self.timeout;
        let before = self.read_bytes.load(Ordering::Relaxed);
        let r = tokio::time::timeout(timeout, self.ctx.read_input_registers(STATUS_ADDRESS, REGISTER_COUNT)).await;
        let words = self.answer(r, before)?;
        match <[u16; 3]>::try_from(words.as_slice()) {
            Ok(w) => Ok(Status::from_registers(w)),
            Err(_) => Err(LinkError::Protocol(format!("{} status registers came back, not 3", words.len()))),
        }
    }

    /// Writes the three command registers (function 16).
    pub async fn write_command(&mut self, command: Command) -> Result<(), LinkError> {
        let timeout = self.timeout;
        let before = self.read_bytes.load(Ordering::Relaxed);
        let r = tokio::time::timeout(timeout, self.ctx.write_multiple_registers(COMMAND_ADDRESS, &command.to_registers())).await;
        self.answer(r, before)
    }

    fn answer<T>(&self, r: Result<tokio_modbus::Result<T>, tokio::time::error::Elapsed>, read_before: u64) -> Result<T, LinkError> {
        let slave = self.slave;
        match r {
            Ok(Ok(Ok(v))) => Ok(v),
            Ok(Ok(Err(exception))) => Err(LinkError::Exception { slave, exception: exception.to_string() }),
            Ok(Err(tokio_modbus::Error::Transport(e))) => match e.kind() {
                std::io::ErrorKind::InvalidData => {
                    Err(LinkError::Garbled { slave, bytes: self.read_bytes.load(Ordering::Relaxed) - read_before })
                }
                _ => Err(LinkError::Closed(e)),
            },
            Ok(Err(e @ tokio_modbus::Error::Protocol(_))) => Err(LinkError::Mismatch(e.to_string())),
            Err(_) => {
                let bytes = self.read_bytes.load(Ordering::Relaxed) - read_before;
                if bytes > 0 {
                    Err(LinkError::Garbled { slave, bytes })
                } else {
                    Err(LinkError::NoAnswer { slave, timeout_ms: self.timeout.as_millis() as u64 })
                }
            }
        }
    }
}

fn serial_advice(path: &str, e: &tokio_serial::Error) -> String {
    use tokio_serial::ErrorKind;
    match e.kind() {
        ErrorKind::NoDevice => format!("{e}: no such device; is the USB-RS485 adapter plugged in (ls /dev/ttyUSB* /dev/serial/by-id)?"),
        ErrorKind::Io(std::io::ErrorKind::NotFound) => {
            format!("{e}: no such device; is the USB-RS485 adapter plugged in (ls /dev/ttyUSB*)?")
        }
        ErrorKind::Io(std::io::ErrorKind::PermissionDenied) => {
            format!("{e}: permission denied; add the user to the `dialout` group (sudo usermod -aG dialout $USER, then log in again)")
        }
        _ if e.to_string().contains("busy") => format!("{e}: another program holds the port (`fuser -v {path}` names it)"),
        _ => e.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ports_parse_or_say_how_to_write_them() {
        assert_eq!("/dev/ttyUSB0".parse::<Port>(), Ok(Port::Serial("/dev/ttyUSB0".into())));
        assert_eq!("tcp://127.0.0.1:5020".parse::<Port>(), Ok(Port::Tcp("127.0.0.1:5020".into())));
        assert_eq!("tcp://127.0.0.1:5020".parse::<Port>().unwrap().to_string(), "tcp://127.0.0.1:5020");
        for bad in ["ttyUSB0", "tcp://127.0.0.1", "tcp://:502", "tcp://h:99999", ""] {
            let e = bad.parse::<Port>().unwrap_err();
            assert!(e.contains("tcp://HOST:PORT"), "{bad}: {e}");
        }
    }
}
