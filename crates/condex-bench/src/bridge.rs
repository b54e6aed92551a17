//! `condex bench bridge`: how late the cell's depth frames reach a remote peer through the
//! bridge. A real `condex node bridge` process forwards `camera/depth` (640x480 f32, 1.2 MB)
//! from iceoryx2 to zenoh on loopback; this process publishes the frames at 30 Hz and, as a
//! zenoh peer, receives them. Latency: the frame's publish stamp (CLOCK_MONOTONIC, same host)
//! to the zenoh callback, p50/p99/max; and how many arrived.

use anyhow::{Context, Result, bail};
use condex_bus::{Bus, Topics};
use condex_cell::launcher::quantile;
use condex_msgs::{DepthFrame, now_ns};
use serde_json::json;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

#[derive(clap::Args)]
pub struct BenchBridgeArgs {
    /// Seconds of 30 Hz frames.
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    #[arg(long, default_value = "logs/bench-bridge.json")]
    pub out: PathBuf,
}

pub fn run(a: &BenchBridgeArgs) -> Result<()> {
    if cfg!(debug_assertions) {
        eprintln!("warning: built without --release; these figures are not representative");
    }
    let ns = format!("bench-bridge-{}", std::process::id());
    let cell_id = format!("bench{}", std::process::id());
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let dir = a.out.parent().filter(|d| !d.as_os_str().is_empty()).map(PathBuf::from).unwrap_or_else(|| PathBuf::from("."));
    std::fs::create_dir_all(&dir)?;
    let config = dir.join("bench-bridge.toml");
    std::fs::write(
        &config,
        format!(
            "cell_id = \"{cell_id}\"\nmode = \"peer\"\nlisten = [\"{endpoint}\"]\nconnect = []\nmulticast_scouting = false\n[[out]]\ntopic = \"camera/depth\"\nmax_rate_hz = 30.0\n"
        ),
    )?;
    let log_path = dir.join("bench-bridge.log");
    let bridge = BridgeProcess::start(&ns, &config, &log_path)?;
    let result = (|| -> Result<serde_json::Value> {
        let session = zenoh::open(crate::ipc::zenoh_config(Some("tcp/127.0.0.1:0"), Some(&endpoint))?)
            .wait()
            .map_err(|e| anyhow::anyhow!("opening the zenoh peer: {e}"))?;
        let latencies: Arc<Mutex<Vec<f64>>> = Arc::default();
        let sink = latencies.clone();
        // The publish stamp: header.stamp_ns of the wire payload (after the 16-byte wire
        // header and the 8-byte sequence number).
        let at = condex_msgs::wire::HEADER_LEN + 8;
        let _sub = session
            .declare_subscriber(format!("condex/{cell_id}/camera/depth"))
            .callback(move |sample| {
                let now = now_ns();
                let bytes = sample.payload().to_bytes();
                if bytes.len() >= at + 8 {
                    let stamp = u64::from_le_bytes(bytes[at..at + 8].try_into().expect("8 bytes"));
                    sink.lock().expect("not poisoned").push(now.saturating_sub(stamp) as f64 * 1e-6);
                }
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("subscribing: {e}"))?;
        let bus = Bus::open("bench-bridge", &ns)?;
        let topics = Topics::default();
        let mut frames = bus.publisher::<DepthFrame>(&topics.depth, "camera_depth_optical_frame")?;
        // Until the peer connected and the first frame made it through.
        let warm = Instant::now();
        while latencies.lock().expect("not poisoned").is_empty() {
            if warm.elapsed() > Duration::from_secs(30) {
                bail!("no frame reached the zenoh peer in 30 s; see {}", log_path.display());
            }
            frames.send_with(|m| {
                m.width = 640;
                m.height = 480;
                m.intrinsics = [525.0, 525.0, 319.5, 239.5];
                m.depth_m.fill(0.6);
            })?;
            std::thread::sleep(Duration::from_millis(100));
        }
        latencies.lock().expect("not poisoned").clear();
        let count = (a.seconds * 30.0) as u64;
        println!("sending {count} frames at 30 Hz through the bridge");
        let t0 = Instant::now();
        for i in 0..count {
            let due = t0 + Duration::from_secs_f64(i as f64 / 30.0);
            if let Some(w) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(w);
            }
            frames.send_with(|m| {
                m.width = 640;
                m.height = 480;
                m.intrinsics = [525.0, 525.0, 319.5, 239.5];
                m.capture_stamp_ns = now_ns();
                m.depth_m.fill(0.5 + (i % 100) as f32 * 1e-3);
            })?;
        }
        std::thread::sleep(Duration::from_millis(500));
        let v = latencies.lock().expect("not poisoned").clone();
        let (p50, p99, max) = (quantile(&v, 0.5), quantile(&v, 0.99), v.iter().cloned().fold(0.0, f64::max));
        println!("bridge frame latency p50: {p50:.2} ms");
        println!("bridge frame latency p99: {p99:.2} ms");
        println!("bridge frame latency max: {max:.2} ms");
        println!("bridge frames delivered: {} of {count}", v.len());
        Ok(
            json!({ "frames_sent": count, "frames_delivered": v.len(), "p50_ms": p50, "p99_ms": p99, "max_ms": max, "frame_bytes": size_of::<DepthFrame>(), "machine": crate::machine_note() }),
        )
    })();
    drop(bridge);
    let report = result?;
    std::fs::write(&a.out, serde_json::to_string_pretty(&report)? + "\n").with_context(|| format!("writing {}", a.out.display()))?;
    println!("wrote {}", a.out.display());
    Ok(())
}

/// A `condex node bridge` process on a bridge config, its output in a log file; stopped
/// (SIGTERM) when dropped.
pub(crate) struct BridgeProcess {
    child: std::process::Child,
}

impl BridgeProcess {
    /// Starts it in bus namespace `ns` and waits until it says it is ready (60 s at most).
    pub(crate) fn start(ns: &str, config: &std::path::Path, log_path: &std::path::Path) -> Result<Self> {
        let log = std::fs::File::create(log_path)?;
        let child = std::process::Command::new(std::env::current_exe()?)
            .args(["node", "bridge", "--namespace", ns, "--bridge"])
            .arg(config)
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .context("starting the bridge node")?;
        let mut bridge = Self { child };
        let started = Instant::now();
        while !std::fs::read_to_string(log_path).unwrap_or_default().contains("condex node bridge ready") {
            if let Some(s) = bridge.child.try_wait()? {
                bail!("the bridge exited ({s}): {}", std::fs::read_to_string(log_path).unwrap_or_default());
            }
            if started.elapsed() > Duration::from_secs(60) {
                bail!("the bridge did not get ready in 60 s; see {}", log_path.display());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        Ok(bridge)
    }
}

impl Drop for BridgeProcess {
    fn drop(&mut self) {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let _ = self.child.wait();
    }
}
