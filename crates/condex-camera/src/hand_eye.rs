//! Hand-eye calibration: AX = XB from pairs of (robot pose, camera-observed target pose),
//! solved with Park & Martin's method (1994) on nalgebra: the rotation from the matrix of the
//! motions' rotation logarithms, `R_X = (M^T M)^(-1/2) M^T` with `M = sum b_i a_i^T`, then the
//! translation by linear least squares over `(R_A - I) t_X = R_X t_B - t_A`.
//!
//! - Eye-in-hand (camera on the arm, target fixed): X = `tcp_from_camera`,
//!   A = `base_from_tcp_j^-1 base_from_tcp_i`, B = `camera_from_target_j camera_from_target_i^-1`.
//! - Eye-to-hand (camera fixed, target on the arm): X = `base_from_camera`,
//!   A = `base_from_tcp_i base_from_tcp_j^-1`, B = `camera_from_target_i camera_from_target_j^-1`.
//!
//! Motions are taken between every pair of poses. Residuals are the mean rotation (deg) and
//! translation (m) disagreement of AX and XB over those motions.

use nalgebra::{Isometry3, Matrix3, Rotation3, SymmetricEigen, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Where the camera is mounted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mount {
    /// Camera on the arm; the result is `tcp_from_camera`.
    EyeInHand,
    /// Camera fixed in the cell; the result is `base_from_camera`.
    EyeToHand,
}

impl Mount {
    pub fn name(self) -> &'static str {
        match self {
            Mount::EyeInHand => "eye-in-hand",
            Mount::EyeToHand => "eye-to-hand",
        }
    }
}

/// One calibration sample: the robot's TCP pose and the target pose the camera saw.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PosePair {
    pub base_from_tcp: Isometry3<f64>,
    pub camera_from_target: Isometry3<f64>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandEyeResult {
    /// `tcp_from_camera` (eye-in-hand) or `base_from_camera` (eye-to-hand).
    pub transform: Isometry3<f64>,
    pub residual_rotation_deg: f64,
    pub residual_translation_m: f64,
    pub motions: usize,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HandEyeError {
    #[error("{0} pose pairs: hand-eye calibration needs at least 3 (15 or more recommended)")]
    TooFewPoses(usize),
    #[error("pose pair {0} is not finite")]
    NonFinite(usize),
    #[error("{0} pose pairs: at most {MAX_POSES} (the solve uses every pair of poses; 15 to 50 calibrate a cell)")]
    TooManyPoses(usize),
    #[error("the solution is not a plausible camera pose ({0}): check that the poses file is in meters and its pairs belong together")]
    Implausible(String),
    #[error("the robot poses rotate about fewer than two distinct axes; vary the orientation between poses")]
    Degenerate,
}

fn motions(mount: Mount, pairs: &[PosePair]) -> Vec<(Isometry3<f64>, Isometry3<f64>)> {
    let mut out = Vec::new();
    for i in 0..pairs.len() {
        for j in i + 1..pairs.len() {
            let (pi, pj) = (&pairs[i].base_from_tcp, &pairs[j].base_from_tcp);
            let (ci, cj) = (&pairs[i].camera_from_target, &pairs[j].camera_from_target);
            out.push(match mount {
                Mount::EyeInHand => (pj.inverse() * pi, cj * ci.inverse()),
                Mount::EyeToHand => (pi * pj.inverse(), ci * cj.inverse()),
            });
        }
    }
    out
}

/// The most pose pairs [`solve`] takes: it forms every pair of them (n^2/2 motions).
pub const MAX_POSES: usize = 500;

/// Solves AX = XB for `mount` from `pairs`.
pub fn solve(mount: Mount, pairs: &[PosePair]) -> Result<HandEyeResult, HandEyeError> {
    if pairs.len() < 3 {
        return Err(HandEyeError::TooFewPoses(pairs.len()));
    }
    if pairs.len() > MAX_POSES {
        return Err(HandEyeError::TooManyPoses(pairs.len()));
    }
    for (i, p) in pairs.iter().enumerate() {
        let finite = |iso: &Isometry3<f64>| iso.translation.vector.iter().chain(iso.rotation.coords.iter()).all(|v| v.is_finite());
        if !finite(&p.base_from_tcp) || !finite(&p.camera_from_target) {
            return Err(HandEyeError::NonFinite(i));
        }
    }
    let ab = motions(mount, pairs);
    // Rotation: M = sum beta alpha^T over motions with a usable rotation.
    let mut m = Matrix3::zeros();
    let mut used = 0;
    for (a, b) in &ab {
        let alpha = a.rotation.scaled_axis();
        let beta = b.rotation.scaled_axis();
        if alpha.norm() < 1e-6 {
            continue;
        }
        m += beta * alpha.transpose();
        used += 1;
    }
    // (M^T M)^(-1/2) M^T, via the eigen decomposition of the symmetric M^T M.
    let mtm = m.transpose() * m;
    let eig = SymmetricEigen::new(mtm);
    if used < 2 || eig.eigenvalues.iter().any(|&l| l < 1e-10) {
        return Err(HandEyeError::Degenerate);
    }
    let inv_sqrt = eig.eigenvectors * Matrix3::from_diagonal(&eig.eigenvalues.map(|l| 1.0 / l.sqrt())) * eig.eigenvectors.transpose();
    let r = inv_sqrt * m.transpose();
    let r_x = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r));
    // Translation: stack (R_A - I) t = R_X t_B - t_A and solve the normal equations.
    let mut ata = Matrix3::zeros();
    let mut atb = Vector3::zeros();
    for (a, b) in &ab {
        let ra = a.rotation.to_rotation_matrix().into_inner() - Matrix3::identity();
        let rhs = r_x * b.translation.vector - a.translation.vector;
        ata += ra.transpose() * ra;
        atb += ra.transpose() * rhs;
    }
    let t = ata.try_inverse().ok_or(HandEyeError::Degenerate)? * atb;
    let x = Isometry3::from_parts(Translation3::from(t), r_x);
    let (mut rot, mut trans) = (0.0, 0.0);
    for (a, b) in &ab {
        let d = (a * x).inverse() * (x * b);
        rot += d.rotation.angle().to_degrees();
        trans += d.translation.vector.norm();
    }
    let n = ab.len() as f64;
    let result = HandEyeResult { transform: x, residual_rotation_deg: rot / n, residual_translation_m: trans / n, motions: ab.len() };
    let t_m = result.transform.translation.vector.norm();
    if !(result.residual_rotation_deg.is_finite() && result.residual_translation_m.is_finite() && t_m.is_finite()) {
        return Err(HandEyeError::Implausible(format!(
            "residuals {} deg and {} m",
            result.residual_rotation_deg, result.residual_translation_m
        )));
    }
    if t_m > crate::calibration::MAX_TRANSLATION_M {
        return Err(HandEyeError::Implausible(format!("a translation of {t_m:.3e} m")));
    }
    Ok(result)
}

/// `condex calibrate hand-eye --poses FILE`: the input.
///
/// ```toml
/// mount = "eye-to-hand"     # or "eye-in-hand"
/// [[pairs]]
/// base_from_tcp = { translation_m = [0.5, 0.0, 0.4], rotation_xyzw = [1.0, 0.0, 0.0, 0.0] }
/// camera_from_target = { translation_m = [0.0, 0.0, 0.6], rotation_xyzw = [0.0, 0.0, 0.0, 1.0] }
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PosesFile {
    pub mount: Mount,
    pub pairs: Vec<PairToml>,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PairToml {
    pub base_from_tcp: crate::PoseToml,
    pub camera_from_target: crate::PoseToml,
}

/// The output, `calibration/hand_eye.toml`: the transform with its provenance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandEyeFile {
    pub provenance: crate::Provenance,
    pub mount: Mount,
    /// `tcp_from_camera` (eye-in-hand) or `base_from_camera` (eye-to-hand).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tcp_from_camera: Option<crate::PoseToml>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base_from_camera: Option<crate::PoseToml>,
    /// From a sphere calibration: the target's center on the TCP (eye-to-hand) or in the base
    /// (eye-in-hand), m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_m: Option<[f64; 3]>,
    /// From a sphere calibration: per pose, the distance between where the camera saw the
    /// target and where the arm put it, m.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub residuals_m: Vec<f64>,
}

impl PosesFile {
    /// Parses and checks the poses; errors name the file and the pair.
    pub fn parse(text: &str, path: &std::path::Path) -> Result<Vec<PosePair>, crate::CalibrationError> {
        let raw: PosesFile =
            toml::from_str(text).map_err(|e| crate::CalibrationError::Parse { path: path.to_owned(), message: e.to_string() })?;
        raw.pairs
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let field = |name: &str, message: String| crate::CalibrationError::Field {
                    path: path.to_owned(),
                    field: format!("pairs[{i}].{name}"),
                    message,
                };
                Ok(PosePair {
                    base_from_tcp: p.base_from_tcp.to_isometry().map_err(|m| field("base_from_tcp", m))?,
                    camera_from_target: p.camera_from_target.to_isometry().map_err(|m| field("camera_from_target", m))?,
                })
            })
            .collect()
    }
}

/// Where the camera is, as the planner needs it: fixed in the base frame, or on the TCP.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CameraMount {
    EyeToHand { base_from_camera: Isometry3<f64> },
    EyeInHand { tcp_from_camera: Isometry3<f64> },
}

impl CameraMount {
    /// The camera in the base frame when the TCP was at `base_from_tcp` (eye-in-hand: at the
    /// frame's capture).
    pub fn base_from_camera(&self, base_from_tcp: &Isometry3<f64>) -> Isometry3<f64> {
        match self {
            CameraMount::EyeToHand { base_from_camera } => *base_from_camera,
            CameraMount::EyeInHand { tcp_from_camera } => base_from_tcp * tcp_from_camera,
        }
    }
}

impl HandEyeFile {
    /// Reads `calibration/hand_eye.toml`; errors name the file and the field.
    pub fn load(path: &std::path::Path) -> Result<Self, crate::CalibrationError> {
        let text = condex_files::read_to_string(path, condex_files::CONFIG_MAX_BYTES)
            .map_err(|source| crate::CalibrationError::Io { path: path.to_owned(), source })?;
        let file: HandEyeFile =
            toml::from_str(&text).map_err(|e| crate::CalibrationError::Parse { path: path.to_owned(), message: e.to_string() })?;
        file.mount_transform(path)?;
        Ok(file)
    }

    /// The transform the mount calls for; an error when it is missing or not a rigid pose.
    pub fn mount_transform(&self, path: &std::path::Path) -> Result<CameraMount, crate::CalibrationError> {
        let field =
            |name: &str, message: String| crate::CalibrationError::Field { path: path.to_owned(), field: name.to_string(), message };
        let (name, pose) = match self.mount {
            Mount::EyeToHand => ("base_from_camera", self.base_from_camera),
            Mount::EyeInHand => ("tcp_from_camera", self.tcp_from_camera),
        };
        let pose = pose.ok_or_else(|| field(name, format!("missing: an {} calibration gives `{name}`", self.mount.name())))?;
        let iso = pose.to_isometry().map_err(|m| field(name, m))?;
        Ok(match self.mount {
            Mount::EyeToHand => CameraMount::EyeToHand { base_from_camera: iso },
            Mount::EyeInHand => CameraMount::EyeInHand { tcp_from_camera: iso },
        })
    }

    pub fn new(mount: Mount, result: &HandEyeResult, date: &str, poses: usize) -> Self {
        let pose = Some(crate::PoseToml::from_isometry(&result.transform));
        Self {
            provenance: crate::Provenance {
                date: date.to_string(),
                method: format!("Park-Martin AX = XB (condex calibrate hand-eye), {poses} poses, {} motions", result.motions),
                notes: String::new(),
                residual_rotation_deg: Some(result.residual_rotation_deg),
                residual_translation_m: Some(result.residual_translation_m),
            },
            mount,
            tcp_from_camera: if mount == Mount::EyeInHand { pose } else { None },
            base_from_camera: if mount == Mount::EyeToHand { pose } else { None },
            target_m: None,
            residuals_m: Vec::new(),
        }
    }

    /// The file of a sphere calibration ([`crate::target::solve_points`]).
    pub fn from_points(mount: Mount, result: &crate::target::PointsResult, date: &str, method: String) -> Self {
        let pose = Some(crate::PoseToml::from_isometry(&result.transform));
        Self {
            provenance: crate::Provenance {
                date: date.to_string(),
                method,
                notes: String::new(),
                residual_rotation_deg: None,
                residual_translation_m: Some(result.rms_m()),
            },
            mount,
            tcp_from_camera: if mount == Mount::EyeInHand { pose } else { None },
            base_from_camera: if mount == Mount::EyeToHand { pose } else { None },
            target_m: Some(result.target.coords.into()),
            residuals_m: result.residuals_m.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_distr::{Distribution, Normal};

    fn random_pose(rng: &mut impl rand::Rng, spread_m: f64, spread_rad: f64) -> Isometry3<f64> {
        Isometry3::new(
            Vector3::new(
                rng.random_range(-spread_m..spread_m),
                rng.random_range(-spread_m..spread_m),
                rng.random_range(-spread_m..spread_m),
            ),
            Vector3::new(
                rng.random_range(-spread_rad..spread_rad),
                rng.random_range(-spread_rad..spread_rad),
                rng.random_range(-spread_rad..spread_rad),
            ),
        )
    }

    fn noisy(iso: &Isometry3<f64>, rng: &mut impl rand::Rng, rot_deg: f64, trans_m: f64) -> Isometry3<f64> {
        let n = Normal::new(0.0, 1.0).unwrap();
        let mut v = || n.sample(rng);
        let dr = Vector3::new(v(), v(), v()) * (rot_deg.to_radians() / 3f64.sqrt());
        let dt = Vector3::new(v(), v(), v()) * (trans_m / 3f64.sqrt());
        Isometry3::new(dt, dr) * iso
    }

    /// Synthetic pairs for `mount` around a true X, with per-pose noise on both sides.
    fn synthetic(mount: Mount, x: &Isometry3<f64>, n: usize, rot_deg: f64, trans_m: f64, seed: u64) -> Vec<PosePair> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let fixed = Isometry3::new(Vector3::new(0.5, 0.1, 0.0), Vector3::new(0.1, -0.2, 0.3)); // base_from_target or tcp_from_target
        (0..n)
            .map(|_| {
                let base_from_tcp = Isometry3::translation(0.5, 0.0, 0.4) * random_pose(&mut rng, 0.15, 0.6);
                let camera_from_target = match mount {
                    Mount::EyeInHand => (base_from_tcp * x).inverse() * fixed,
                    Mount::EyeToHand => x.inverse() * base_from_tcp * fixed,
                };
                PosePair {
                    base_from_tcp: noisy(&base_from_tcp, &mut rng, rot_deg, trans_m),
                    camera_from_target: noisy(&camera_from_target, &mut rng, rot_deg, trans_m),
                }
            })
            .collect()
    }

    #[test]
    fn recovers_x_exactly_without_noise() {
        let x = Isometry3::new(Vector3::new(0.05, -0.03, 0.1), Vector3::new(0.2, 0.4, -1.0));
        for mount in [Mount::EyeInHand, Mount::EyeToHand] {
            let r = solve(mount, &synthetic(mount, &x, 10, 0.0, 0.0, 1)).unwrap();
            assert!(r.transform.rotation.angle_to(&x.rotation) < 1e-9, "{mount:?}");
            assert!((r.transform.translation.vector - x.translation.vector).norm() < 1e-9, "{mount:?}");
            assert!(r.residual_translation_m < 1e-9);
        }
    }

    #[test]
    fn meets_the_accuracy_target_with_realistic_noise() {
        // 15 poses, 0.1 deg / 0.5 mm noise: under 0.2 deg and 2 mm (OpenCV: ~0.09 deg / 0.8 mm).
        let x = Isometry3::new(Vector3::new(0.04, 0.02, 0.08), Vector3::new(-0.3, 0.2, 1.2));
        for mount in [Mount::EyeInHand, Mount::EyeToHand] {
            let mut worst = (0.0f64, 0.0f64);
            for seed in 0..20 {
                let r = solve(mount, &synthetic(mount, &x, 15, 0.1, 0.0005, seed)).unwrap();
                worst.0 = worst.0.max(r.transform.rotation.angle_to(&x.rotation).to_degrees());
                worst.1 = worst.1.max((r.transform.translation.vector - x.translation.vector).norm());
            }
            eprintln!("{mount:?}: worst over 20 runs {:.3} deg, {:.2} mm", worst.0, worst.1 * 1e3);
            assert!(worst.0 < 0.2 && worst.1 < 0.002, "{mount:?}: worst over 20 runs {:.3} deg, {:.2} mm", worst.0, worst.1 * 1e3);
        }
    }

    #[test]
    fn poses_files_parse_and_name_bad_pairs() {
        let text = r#"
mount = "eye-to-hand"
[[pairs]]
base_from_tcp = { translation_m = [0.5, 0.0, 0.4], rotation_xyzw = [1.0, 0.0, 0.0, 0.0] }
camera_from_target = { translation_m = [0.0, 0.0, 0.6], rotation_xyzw = [0.0, 0.0, 0.0, 1.0] }
[[pairs]]
base_from_tcp = { translation_m = [0.5, 0.0, 0.4], rotation_xyzw = [1.0, 1.0, 0.0, 0.0] }
camera_from_target = { translation_m = [0.0, 0.0, 0.6], rotation_xyzw = [0.0, 0.0, 0.0, 1.0] }
"#;
        let e = PosesFile::parse(text, std::path::Path::new("poses.toml")).unwrap_err().to_string();
        assert!(e.contains("poses.toml") && e.contains("pairs[1].base_from_tcp"), "{e}");
        let ok = text.replace("[1.0, 1.0, 0.0, 0.0]", "[1.0, 0.0, 0.0, 0.0]");
        assert_eq!(PosesFile::parse(&ok, std::path::Path::new("poses.toml")).unwrap().len(), 2);
        // A pose at 1e300 m (or in millimeters) is refused, naming the pair.
        let far = ok.replacen("translation_m = [0.0, 0.0, 0.6]", "translation_m = [0.0, 0.0, 1e300]", 1);
        let e = PosesFile::parse(&far, std::path::Path::new("poses.toml")).unwrap_err().to_string();
        assert!(e.contains("pairs[0].camera_from_target") && e.contains("within 10 m"), "{e}");
    }

    #[test]
    fn too_many_poses_and_an_implausible_solution_are_errors() {
        let x = Isometry3::new(Vector3::new(0.05, -0.03, 0.1), Vector3::new(0.2, 0.4, -1.0));
        let many = synthetic(Mount::EyeToHand, &x, MAX_POSES + 1, 0.0, 0.0, 3);
        assert_eq!(solve(Mount::EyeToHand, &many).unwrap_err(), HandEyeError::TooManyPoses(MAX_POSES + 1));
        assert!(solve(Mount::EyeToHand, &many[..MAX_POSES]).is_ok());
        // One pose pair 1e300 m away (finite): no calibration comes of it.
        let mut pairs = synthetic(Mount::EyeToHand, &x, 10, 0.0, 0.0, 4);
        pairs[3].camera_from_target.translation.vector.z = 1e300;
        let e = solve(Mount::EyeToHand, &pairs).unwrap_err();
        assert!(matches!(e, HandEyeError::Implausible(_)), "{e}");
    }

    #[test]
    fn degenerate_and_short_inputs_are_errors() {
        let p = PosePair { base_from_tcp: Isometry3::identity(), camera_from_target: Isometry3::identity() };
        assert_eq!(solve(Mount::EyeInHand, &[p, p]).unwrap_err(), HandEyeError::TooFewPoses(2));
        assert_eq!(solve(Mount::EyeInHand, &[p, p, p, p]).unwrap_err(), HandEyeError::Degenerate);
        let mut bad = p;
        bad.base_from_tcp.translation.vector.x = f64::NAN;
        assert_eq!(solve(Mount::EyeInHand, &[p, bad, p]).unwrap_err(), HandEyeError::NonFinite(1));
    }
}
