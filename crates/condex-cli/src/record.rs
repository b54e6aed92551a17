//! `condex record info|recover`: what a recording holds, and saving a killed recorder's file.

use anyhow::Result;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct InfoArgs {
    pub file: PathBuf,
    /// Print the figures as JSON instead.
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args)]
pub struct RecoverArgs {
    pub file: PathBuf,
    /// Where the complete copy goes (default: FILE with `.recovered.mcap`).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn info(a: &InfoArgs) -> Result<()> {
    let info = condex_record::info(&a.file)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&info)?);
        return Ok(());
    }
    println!("file: {} ({:.1} MB)", info.path.display(), info.file_bytes as f64 / 1e6);
    println!("profile: {} ({})", info.profile, info.library);
    println!("messages: {}", info.messages);
    if info.messages > 0 {
        println!("start: {}", condex_record::time::utc_text(info.start_ns));
        println!("end: {}", condex_record::time::utc_text(info.end_ns));
        println!("duration: {:.1} s", info.duration_s());
    }
    match info.dropped() {
        Some(0) => println!("dropped: 0"),
        Some(n) => println!(
            "dropped: {n} (per topic: {})",
            info.recorder.as_ref().and_then(|r| r.get("channels")).map(String::as_str).unwrap_or("?")
        ),
        None => println!("dropped: unknown (no condex.recorder record: not written by the condex recorder, or recovered)"),
    }
    let width = info.topics.iter().map(|t| t.topic.len()).max().unwrap_or(5).max(5);
    println!("{:width$}  {:>8}  {:>10}  schema", "topic", "messages", "MB");
    for t in &info.topics {
        println!("{:width$}  {:>8}  {:>10.2}  {}", t.topic, t.messages, t.bytes as f64 / 1e6, t.schema);
    }
    Ok(())
}

fn default_out(file: &Path) -> PathBuf {
    let stem = file.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "recording".into());
    file.with_file_name(format!("{stem}.recovered.mcap"))
}

pub fn recover(a: &RecoverArgs) -> Result<()> {
    let out = a.out.clone().unwrap_or_else(|| default_out(&a.file));
    let r = condex_record::recover(&a.file, &out)?;
    for d in &r.skipped {
        println!("{}: skipped {} at byte offset {} (its messages are lost)", a.file.display(), d.what, d.offset);
    }
    match &r.damage {
        None if r.skipped.is_empty() => {
            println!("{} was complete; copied its {} messages to {}", a.file.display(), r.messages, out.display())
        }
        None => println!(
            "{}: {} damaged chunk(s) skipped; the other {} messages saved to {}",
            a.file.display(),
            r.skipped.len(),
            r.messages,
            out.display()
        ),
        Some(d) => println!(
            "{}: readable up to byte {} ({}); {} messages saved to {}",
            a.file.display(),
            d.offset,
            d.what,
            r.messages,
            out.display()
        ),
    }
    Ok(())
}
