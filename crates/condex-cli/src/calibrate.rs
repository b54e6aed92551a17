//! `condex calibrate hand-eye --poses FILE`: solves AX = XB (Park-Martin) and writes the
//! hand-eye TOML with its provenance and residuals.

use anyhow::{Context, Result};
use condex_camera::hand_eye::{self, HandEyeFile, PosesFile};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct HandEyeArgs {
    /// Pose pairs (see `condex_camera::hand_eye::PosesFile` for the format).
    #[arg(long)]
    pub poses: PathBuf,
    #[arg(long, default_value = "calibration/hand_eye.toml")]
    pub out: PathBuf,
}

/// Today's date (UTC) as YYYY-MM-DD, from the system clock.
pub fn today() -> String {
    let days = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs() / 86_400).unwrap_or(0) as i64;
    let (y, m, d) = civil_from_days(days);
    format!("{y:04}-{m:02}-{d:02}")
}

/// (year, month, day) of a day count since 1970-01-01 (Howard Hinnant's civil_from_days).
pub fn civil_from_days(days: i64) -> (i64, i64, i64) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

pub fn hand_eye(a: &HandEyeArgs) -> Result<()> {
    let text = std::fs::read_to_string(&a.poses).with_context(|| format!("reading {}", a.poses.display()))?;
    let raw: PosesFile = toml::from_str(&text).with_context(|| format!("parsing {}", a.poses.display()))?;
    let pairs = PosesFile::parse(&text, &a.poses)?;
    let result = hand_eye::solve(raw.mount, &pairs).with_context(|| format!("solving hand-eye from {}", a.poses.display()))?;
    let file = HandEyeFile::new(raw.mount, &result, &today(), pairs.len());
    let header = format!(
        "# Hand-eye calibration written by `condex calibrate hand-eye --poses {}`.\n# {} means {}.\n\n",
        a.poses.display(),
        if raw.mount == hand_eye::Mount::EyeToHand { "base_from_camera" } else { "tcp_from_camera" },
        if raw.mount == hand_eye::Mount::EyeToHand { "the fixed camera's pose in the robot base frame" } else { "the camera's pose in the TCP frame" }
    );
    if let Some(parent) = a.out.parent() {
        std::fs::create_dir_all(parent).ok();
    }
    std::fs::write(&a.out, header + &toml::to_string(&file)?).with_context(|| format!("writing {}", a.out.display()))?;
    println!("poses: {}", pairs.len());
    println!("residual rotation: {:.4} deg", result.residual_rotation_deg);
    println!("residual translation: {:.2} mm", result.residual_translation_m * 1e3);
    println!("wrote {}", a.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn today_is_a_date() {
        let d = super::today();
        assert_eq!(d.len(), 10);
        assert!(d.starts_with("20"), "{d}");
    }
}
