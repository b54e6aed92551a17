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

pub fn hand_eye(a: &HandEyeArgs) -> Result<()> {
    let text = std::fs::read_to_string(&a.poses).with_context(|| format!("reading {}", a.poses.display()))?;
    let raw: PosesFile = toml::from_str(&text).with_context(|| format!("parsing {}", a.poses.display()))?;
    let pairs = PosesFile::parse(&text, &a.poses)?;
    let result = hand_eye::solve(raw.mount, &pairs).with_context(|| format!("solving hand-eye from {}", a.poses.display()))?;
    let file = HandEyeFile::new(raw.mount, &result, &condex_record::time::utc_date(), pairs.len());
    let header = format!(
        "# Hand-eye calibration written by `condex calibrate hand-eye --poses {}`.\n# {} means {}.\n\n",
        a.poses.display(),
        if raw.mount == hand_eye::Mount::EyeToHand { "base_from_camera" } else { "tcp_from_camera" },
        if raw.mount == hand_eye::Mount::EyeToHand {
            "the fixed camera's pose in the robot base frame"
        } else {
            "the camera's pose in the TCP frame"
        }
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
