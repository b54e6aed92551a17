//! `condex calibrate hand-eye --poses FILE`: solves AX = XB (Park-Martin) and writes the
//! hand-eye TOML with its provenance and residuals. `--points FILE` solves from sphere
//! centers the depth camera saw instead (`condex_camera::target`), with per-pose residuals,
//! and refuses a result whose worst residual exceeds `--max-residual-m`.

use anyhow::{Context, Result, bail};
use condex_camera::hand_eye::{self, HandEyeFile, PosesFile};
use condex_camera::target::{self, PointsFile};
use std::path::PathBuf;

/// The calibration targets `capture` can find.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Target {
    /// A sphere of `--diameter-m`: on the arm for a fixed camera, fixed in the cell for a camera
    /// on the arm (the cell's hand-eye calibration says which).
    Sphere,
}

#[derive(clap::Args)]
pub struct CaptureArgs {
    /// The cell config (its bus namespace, robot, calibrations and motion limits).
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "sphere")]
    pub target: Target,
    #[arg(long)]
    pub diameter_m: f64,
    #[arg(long, default_value_t = 15)]
    pub poses: usize,
    /// Eye-to-hand: where the sphere's center roughly is on the TCP, m (`X,Y,Z`; absent:
    /// 0,0,0.05): to aim the poses.
    #[arg(long, value_parser = parse_xyz, allow_hyphen_values = true)]
    pub center_in_tcp_m: Option<[f64; 3]>,
    /// Eye-in-hand: where the fixed sphere's center roughly is in the base, m (`X,Y,Z`);
    /// absent: where the wrist camera sees it at the arm's starting pose.
    #[arg(long, value_parser = parse_xyz, allow_hyphen_values = true)]
    pub target_in_base_m: Option<[f64; 3]>,
    /// Refuse a calibration whose worst per-pose residual exceeds this, m.
    #[arg(long, default_value_t = 0.005)]
    pub max_residual_m: f64,
    #[arg(long, default_value = "calibration/hand_eye.toml")]
    pub out: PathBuf,
    /// Also write the pairs (`condex calibrate hand-eye --points` solves them again).
    #[arg(long)]
    pub points_out: Option<PathBuf>,
    /// Move the arm through the poses (without it they are planned and checked only). Keep
    /// the space around the arm clear.
    #[arg(long)]
    pub yes: bool,
}

/// `X,Y,Z` in meters.
fn parse_xyz(text: &str) -> Result<[f64; 3], String> {
    let values: Vec<f64> = text
        .split(',')
        .map(|v| v.trim().parse::<f64>().map_err(|_| format!("{v:?} is not a number: give X,Y,Z in meters, e.g. 0.4,-0.1,0.2")))
        .collect::<Result<_, _>>()?;
    match values[..] {
        [x, y, z] if values.iter().all(|v| v.is_finite()) => Ok([x, y, z]),
        _ => Err(format!("{text:?}: give three finite numbers X,Y,Z in meters, e.g. 0.4,-0.1,0.2")),
    }
}

pub fn capture(a: &CaptureArgs) -> Result<()> {
    let config = condex_cell::config::CellConfig::load(a.config.as_deref())?;
    if !(a.max_residual_m > 0.0 && a.max_residual_m <= 0.1) {
        bail!("--max-residual-m {} is outside (0, 0.1] m", a.max_residual_m);
    }
    let mut options = condex_cell::capture::CaptureOptions::new(a.diameter_m, a.poses);
    options.center_in_tcp_guess_m = a.center_in_tcp_m;
    options.target_in_base_guess_m = a.target_in_base_m;
    options.yes = a.yes;
    let c = condex_cell::capture::run(&config, &options, &mut |line| println!("{line}"))?;
    let r = &c.result;
    for (i, e) in r.residuals_m.iter().enumerate() {
        println!("pair {i}: residual {:.2} mm", e * 1e3);
    }
    let mount = c.mount;
    let d = c.initial.inverse() * r.transform;
    let target_frame = if mount == hand_eye::Mount::EyeToHand { "on the TCP" } else { "in the base" };
    println!(
        "uncertainty (1 sigma, from the residuals): {:.2} mm, {:.3} deg",
        r.translation_sigma_m * 1e3,
        r.rotation_sigma_rad.to_degrees()
    );
    println!(
        "{} pairs ({} poses skipped): residual rms {:.2} mm, worst {:.2} mm; the sphere's center at ({:.4}, {:.4}, {:.4}) m {target_frame}; {:.2} deg and {:.1} mm from the calibration it started from",
        c.pairs.len(),
        c.skipped.len(),
        r.rms_m() * 1e3,
        r.max_m() * 1e3,
        r.target.x,
        r.target.y,
        r.target.z,
        d.rotation.angle().to_degrees(),
        d.translation.vector.norm() * 1e3
    );
    if let Some(path) = &a.points_out {
        let file = target::PointsFile {
            mount,
            diameter_m: Some(a.diameter_m),
            pairs: c
                .pairs
                .iter()
                .map(|p| target::PointPairToml {
                    base_from_tcp: condex_camera::PoseToml::from_isometry(&p.base_from_tcp),
                    target_in_camera_m: p.target_in_camera.coords.into(),
                })
                .collect(),
        };
        write(path, format!("# Sphere centers written by `condex calibrate capture`.\n\n{}", toml::to_string(&file)?))?;
        println!("wrote {}", path.display());
    }
    r.check(a.max_residual_m).map_err(|e| anyhow::anyhow!("{e}: the calibration is not written"))?;
    let method = format!(
        "condex calibrate capture: a {:.3} m sphere {} seen at {} poses, point-set registration with its position unknown",
        a.diameter_m,
        if mount == hand_eye::Mount::EyeToHand { "on the TCP" } else { "fixed in the cell, seen by the camera on the arm," },
        c.pairs.len()
    );
    let file = HandEyeFile::from_points(mount, r, &condex_record::time::utc_date(), method);
    write(&a.out, header(mount, "condex calibrate capture") + &toml::to_string(&file)?)?;
    println!("wrote {}", a.out.display());
    Ok(())
}

#[derive(clap::Args)]
pub struct HandEyeArgs {
    /// Pose pairs (see `condex_camera::hand_eye::PosesFile` for the format).
    #[arg(long, required_unless_present = "points", conflicts_with = "points")]
    pub poses: Option<PathBuf>,
    /// TCP poses and the sphere centers seen (see `condex_camera::target::PointsFile`).
    #[arg(long)]
    pub points: Option<PathBuf>,
    /// With `--points`: refuse a calibration whose worst per-pose residual exceeds this, m.
    #[arg(long, default_value_t = 0.005)]
    pub max_residual_m: f64,
    #[arg(long, default_value = "calibration/hand_eye.toml")]
    pub out: PathBuf,
}

fn header(mount: hand_eye::Mount, command: &str) -> String {
    format!(
        "# Hand-eye calibration written by `{command}`.\n# {} means {}.\n\n",
        if mount == hand_eye::Mount::EyeToHand { "base_from_camera" } else { "tcp_from_camera" },
        if mount == hand_eye::Mount::EyeToHand {
            "the fixed camera's pose in the robot base frame"
        } else {
            "the camera's pose in the TCP frame"
        }
    )
}

fn write(out: &std::path::Path, text: String) -> Result<()> {
    if let Some(parent) = out.parent() {
        std::fs::create_dir_all(parent).ok();
    }
    std::fs::write(out, text).with_context(|| format!("writing {}", out.display()))
}

pub fn hand_eye(a: &HandEyeArgs) -> Result<()> {
    let Some(poses) = &a.poses else { return hand_eye_points(a) };
    let text =
        condex_files::read_to_string(poses, condex_files::CONFIG_MAX_BYTES).with_context(|| format!("reading {}", poses.display()))?;
    let raw: PosesFile = toml::from_str(&text).with_context(|| format!("parsing {}", poses.display()))?;
    let pairs = PosesFile::parse(&text, poses)?;
    let result = hand_eye::solve(raw.mount, &pairs).with_context(|| format!("solving hand-eye from {}", poses.display()))?;
    let file = HandEyeFile::new(raw.mount, &result, &condex_record::time::utc_date(), pairs.len());
    let command = format!("condex calibrate hand-eye --poses {}", poses.display());
    write(&a.out, header(raw.mount, &command) + &toml::to_string(&file)?)?;
    println!("poses: {}", pairs.len());
    println!("residual rotation: {:.4} deg", result.residual_rotation_deg);
    println!("residual translation: {:.2} mm", result.residual_translation_m * 1e3);
    println!("wrote {}", a.out.display());
    Ok(())
}

fn hand_eye_points(a: &HandEyeArgs) -> Result<()> {
    let points = a.points.as_ref().expect("clap requires --poses or --points");
    if !(a.max_residual_m > 0.0 && a.max_residual_m <= 0.1) {
        bail!("--max-residual-m {} is outside (0, 0.1] m", a.max_residual_m);
    }
    let text =
        condex_files::read_to_string(points, condex_files::CONFIG_MAX_BYTES).with_context(|| format!("reading {}", points.display()))?;
    let (mount, pairs) = PointsFile::parse(&text, points)?;
    let result = target::solve_points(mount, &pairs).with_context(|| format!("solving hand-eye from {}", points.display()))?;
    for (i, r) in result.residuals_m.iter().enumerate() {
        println!("pose {i}: residual {:.2} mm", r * 1e3);
    }
    println!("poses: {}, residual rms {:.2} mm, worst {:.2} mm", pairs.len(), result.rms_m() * 1e3, result.max_m() * 1e3);
    result.check(a.max_residual_m).map_err(|e| anyhow::anyhow!("{e}: the calibration is not written"))?;
    let method = format!(
        "sphere centers, point-set registration with the target position unknown (condex calibrate hand-eye --points), {} poses",
        pairs.len()
    );
    let file = HandEyeFile::from_points(mount, &result, &condex_record::time::utc_date(), method);
    write(&a.out, header(mount, &format!("condex calibrate hand-eye --points {}", points.display())) + &toml::to_string(&file)?)?;
    println!("wrote {}", a.out.display());
    Ok(())
}
