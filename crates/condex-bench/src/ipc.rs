//! `condex bench ipc`: one-way latency of a payload from one process to another through
//! iceoryx2 (zero-copy shared memory), zenoh (TCP on loopback, multicast scouting off) and a
//! Unix socket (a copy through the kernel), over payloads 1 KB to 4 MB, each two ways: a
//! spinning receiver (the transport's own cost) and the blocking wake-up the nodes use
//! (iceoryx2 event + WaitSet, a blocking zenoh `recv`, a blocking socket `read`).
//!
//! The parent process sends, a child process (`condex bench ipc --receive ...`) receives;
//! the sender writes CLOCK_MONOTONIC into the payload's first 8 bytes just before handing it
//! to the transport, the receiver subtracts it on arrival (one clock for both processes).
//! For iceoryx2 the payload is loaned in shared memory and never copied; for zenoh and the
//! socket the copy is part of the transport. One figure a line; JSON beside.

use anyhow::{Context, Result, bail};
use condex_msgs::now_ns;
use serde_json::json;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Transport {
    Iceoryx2,
    Zenoh,
    Unix,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Wake {
    Spin,
    Event,
}

#[derive(clap::Args)]
pub struct BenchIpcArgs {
    /// Messages per transport, size and wake-up mode.
    #[arg(long, default_value_t = 300)]
    pub count: usize,
    /// Payload sizes in bytes.
    #[arg(long, value_delimiter = ',', default_value = "1024,16384,262144,1228800,4194304")]
    pub sizes: Vec<usize>,
    #[arg(long, value_delimiter = ',', default_value = "iceoryx2,zenoh,unix")]
    pub transports: Vec<Transport>,
    #[arg(long, default_value = "logs/bench-ipc.json")]
    pub out: PathBuf,
    /// (internal) Run as the receiving child.
    #[arg(long, hide = true)]
    pub receive: Option<Transport>,
    #[arg(long, hide = true)]
    pub wake: Option<Wake>,
    #[arg(long, hide = true)]
    pub size: Option<usize>,
    #[arg(long, hide = true)]
    pub endpoint: Option<String>,
}

/// Percentiles in microseconds.
fn summary(mut ns: Vec<u64>) -> serde_json::Value {
    let p = condex_hw::rt::percentiles(&mut ns, &[50.0, 99.0, 100.0]);
    json!({ "p50_us": p[0] as f64 / 1e3, "p99_us": p[1] as f64 / 1e3, "max_us": p[2] as f64 / 1e3, "n": ns.len() })
}

fn stamp_of(bytes: &[u8]) -> u64 {
    u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes"))
}

pub fn run(a: &BenchIpcArgs) -> Result<()> {
    if let Some(t) = a.receive {
        return receive(t, a.wake.context("--wake")?, a.size.context("--size")?, a.count, a.endpoint.as_deref().context("--endpoint")?);
    }
    if cfg!(debug_assertions) {
        eprintln!("warning: built without --release; these figures are not representative");
    }
    let mut results = Vec::new();
    let mut port = 17_400 + (std::process::id() % 500) as u16 * 2;
    for &size in &a.sizes {
        if size < 8 {
            bail!("--sizes: {size} bytes is too small (the stamp takes 8)");
        }
        for &t in &a.transports {
            for wake in [Wake::Spin, Wake::Event] {
                port += 1;
                let endpoint = match t {
                    Transport::Iceoryx2 => format!("bench-ipc-{}-{port}", std::process::id()),
                    Transport::Zenoh => format!("tcp/127.0.0.1:{port}"),
                    Transport::Unix => {
                        std::env::temp_dir().join(format!("condex-bench-{}-{port}.sock", std::process::id())).display().to_string()
                    }
                };
                let latencies = send(t, wake, size, a.count, &endpoint).with_context(|| format!("{t:?} {wake:?} {size} bytes"))?;
                let s = summary(latencies);
                println!(
                    "ipc {:?} {:?} {} bytes: p50 {:.1} us, p99 {:.1} us, max {:.1} us",
                    t,
                    wake,
                    size,
                    s["p50_us"].as_f64().unwrap_or(0.0),
                    s["p99_us"].as_f64().unwrap_or(0.0),
                    s["max_us"].as_f64().unwrap_or(0.0)
                );
                results.push(json!({ "transport": t, "wake": wake, "bytes": size, "latency": s }));
            }
        }
    }
    let report = json!({ "count": a.count, "results": results, "machine": crate::machine_note() });
    if let Some(parent) = a.out.parent() {
        std::fs::create_dir_all(parent).ok();
    }
    std::fs::write(&a.out, serde_json::to_string_pretty(&report)?).with_context(|| format!("writing {}", a.out.display()))?;
    println!("wrote {}", a.out.display());
    Ok(())
}

/// Spawns the receiver, sends `count` payloads, returns its latencies (ns).
fn send(t: Transport, wake: Wake, size: usize, count: usize, endpoint: &str) -> Result<Vec<u64>> {
    let exe = std::env::current_exe()?;
    let mut child = Command::new(exe)
        .args(["bench", "ipc", "--receive", &format!("{t:?}").to_lowercase(), "--wake", &format!("{wake:?}").to_lowercase()])
        .args(["--size", &size.to_string(), "--count", &count.to_string(), "--endpoint", endpoint])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()?;
    let mut lines = BufReader::new(child.stdout.take().context("child stdout")?).lines();
    let ready = lines.next().context("the receiver exited before it was ready")??;
    if ready != "ready" {
        bail!("the receiver said {ready:?}");
    }
    // Far enough apart that payloads never queue: the figure is latency, not throughput.
    let gap = Duration::from_micros((200 + size as u64 / 1000).max(500));
    match t {
        Transport::Iceoryx2 => {
            use iceoryx2::prelude::*;
            let node = NodeBuilder::new().create::<ipc::Service>().map_err(|e| anyhow::anyhow!("{e:?}"))?;
            let service = node
                .service_builder(&ServiceName::new(endpoint).map_err(|e| anyhow::anyhow!("{e:?}"))?)
                .publish_subscribe::<[u8]>()
                .subscriber_max_buffer_size(4)
                .open_or_create()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            let publisher = service.publisher_builder().initial_max_slice_len(size).create().map_err(|e| anyhow::anyhow!("{e:?}"))?;
            let event = node
                .service_builder(&ServiceName::new(&format!("{endpoint}/event")).map_err(|e| anyhow::anyhow!("{e:?}"))?)
                .event()
                .open_or_create()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            let notifier = event.notifier_builder().create().map_err(|e| anyhow::anyhow!("{e:?}"))?;
            std::thread::sleep(Duration::from_millis(100));
            for _ in 0..count + 10 {
                let mut sample = publisher.loan_slice(size).map_err(|e| anyhow::anyhow!("{e:?}"))?;
                sample.payload_mut()[..8].copy_from_slice(&now_ns().to_le_bytes());
                sample.send().map_err(|e| anyhow::anyhow!("{e:?}"))?;
                if wake == Wake::Event {
                    notifier.notify().map_err(|e| anyhow::anyhow!("{e:?}"))?;
                }
                std::thread::sleep(gap);
            }
        }
        Transport::Zenoh => {
            use zenoh::Wait;
            let session = zenoh::open(zenoh_config(None, Some(endpoint))?).wait().map_err(|e| anyhow::anyhow!("{e}"))?;
            let publisher = session.declare_publisher("condex/bench/ipc").wait().map_err(|e| anyhow::anyhow!("{e}"))?;
            std::thread::sleep(Duration::from_millis(500));
            let mut buf = vec![0u8; size];
            for _ in 0..count + 10 {
                buf[..8].copy_from_slice(&now_ns().to_le_bytes());
                publisher.put(buf.clone()).wait().map_err(|e| anyhow::anyhow!("{e}"))?;
                std::thread::sleep(gap);
            }
        }
        Transport::Unix => {
            let mut stream = std::os::unix::net::UnixStream::connect(endpoint)?;
            let mut buf = vec![0u8; size];
            for _ in 0..count + 10 {
                buf[..8].copy_from_slice(&now_ns().to_le_bytes());
                stream.write_all(&(size as u64).to_le_bytes())?;
                stream.write_all(&buf)?;
                std::thread::sleep(gap);
            }
        }
    }
    let result = lines.next().context("the receiver exited without a result")??;
    let status = child.wait()?;
    if !status.success() {
        bail!("the receiver failed: {status}");
    }
    let latencies: Vec<u64> = serde_json::from_str(&result).context("the receiver's result")?;
    Ok(latencies)
}

/// Loopback zenoh peer config: multicast scouting off, listening or connecting at `endpoint`.
pub(crate) fn zenoh_config(listen: Option<&str>, connect: Option<&str>) -> Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: String| c.insert_json5(k, &v).map_err(|e| anyhow::anyhow!("zenoh config {k}: {e}"));
    set(&mut c, "mode", "\"peer\"".into())?;
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    set(&mut c, "scouting/gossip/enabled", "false".into())?;
    // Loopback only: never listen on (or advertise) another interface.
    set(&mut c, "listen/endpoints", format!("[\"{}\"]", listen.unwrap_or("tcp/127.0.0.1:0")))?;
    if let Some(e) = connect {
        set(&mut c, "connect/endpoints", format!("[\"{e}\"]"))?;
    }
    Ok(c)
}

/// The child: receives `count` payloads (after 10 warm-up ones) and prints their latencies.
fn receive(t: Transport, wake: Wake, size: usize, count: usize, endpoint: &str) -> Result<()> {
    let mut latencies = Vec::with_capacity(count);
    let mut record = |stamp: u64, seen: &mut usize| {
        let now = now_ns();
        *seen += 1;
        if *seen > 10 {
            latencies.push(now.saturating_sub(stamp));
        }
    };
    let mut seen = 0usize;
    let deadline = std::time::Instant::now() + Duration::from_secs(120);
    match t {
        Transport::Iceoryx2 => {
            use iceoryx2::prelude::*;
            let node = NodeBuilder::new().create::<ipc::Service>().map_err(|e| anyhow::anyhow!("{e:?}"))?;
            let service = node
                .service_builder(&ServiceName::new(endpoint).map_err(|e| anyhow::anyhow!("{e:?}"))?)
                .publish_subscribe::<[u8]>()
                .subscriber_max_buffer_size(4)
                .open_or_create()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            let subscriber = service.subscriber_builder().create().map_err(|e| anyhow::anyhow!("{e:?}"))?;
            let event = node
                .service_builder(&ServiceName::new(&format!("{endpoint}/event")).map_err(|e| anyhow::anyhow!("{e:?}"))?)
                .event()
                .open_or_create()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            let listener = event.listener_builder().create().map_err(|e| anyhow::anyhow!("{e:?}"))?;
            println!("ready");
            std::io::stdout().flush()?;
            while seen < count + 10 && std::time::Instant::now() < deadline {
                if wake == Wake::Event {
                    listener.timed_wait(|_| {}, Duration::from_millis(100)).map_err(|e| anyhow::anyhow!("{e:?}"))?;
                }
                while let Some(sample) = subscriber.receive().map_err(|e| anyhow::anyhow!("{e:?}"))? {
                    let bytes = sample.payload();
                    if bytes.len() != size {
                        bail!("got {} bytes, expected {size}", bytes.len());
                    }
                    record(stamp_of(bytes), &mut seen);
                }
                if wake == Wake::Spin {
                    std::hint::spin_loop();
                }
            }
        }
        Transport::Zenoh => {
            use zenoh::Wait;
            let session = zenoh::open(zenoh_config(Some(endpoint), None)?).wait().map_err(|e| anyhow::anyhow!("{e}"))?;
            let subscriber = session.declare_subscriber("condex/bench/ipc").wait().map_err(|e| anyhow::anyhow!("{e}"))?;
            println!("ready");
            std::io::stdout().flush()?;
            while seen < count + 10 && std::time::Instant::now() < deadline {
                let sample = match wake {
                    Wake::Event => subscriber.recv_timeout(Duration::from_millis(100)).map_err(|e| anyhow::anyhow!("{e}"))?,
                    Wake::Spin => subscriber.try_recv().map_err(|e| anyhow::anyhow!("{e}"))?,
                };
                if let Some(sample) = sample {
                    let bytes = sample.payload().to_bytes();
                    record(stamp_of(&bytes), &mut seen);
                }
            }
        }
        Transport::Unix => {
            let _ = std::fs::remove_file(endpoint);
            let listener = std::os::unix::net::UnixListener::bind(endpoint)?;
            println!("ready");
            std::io::stdout().flush()?;
            let (mut stream, _) = listener.accept()?;
            if wake == Wake::Spin {
                stream.set_nonblocking(true)?;
            }
            let mut buf = vec![0u8; size + 8];
            let read_exact = |stream: &mut std::os::unix::net::UnixStream, out: &mut [u8]| -> Result<()> {
                let mut n = 0;
                while n < out.len() {
                    match stream.read(&mut out[n..]) {
                        Ok(0) => bail!("the sender closed the socket"),
                        Ok(k) => n += k,
                        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => std::hint::spin_loop(),
                        Err(e) => return Err(e.into()),
                    }
                }
                Ok(())
            };
            while seen < count + 10 {
                read_exact(&mut stream, &mut buf)?;
                record(stamp_of(&buf[8..]), &mut seen);
            }
            let _ = std::fs::remove_file(endpoint);
        }
    }
    if latencies.len() < count {
        bail!("received {} of {} payloads", latencies.len(), count);
    }
    println!("{}", serde_json::to_string(&latencies)?);
    Ok(())
}
