//! The two 2F models and the mapping between metric commands and register counts: widths
//! through the fully-open and fully-closed position counts the gripper reports
//! ([`Calibration`], measured by `condex hw check robotiq`), speeds and forces through the
//! ranges of the model's datasheet.

use serde::{Deserialize, Serialize};

/// Which 2F gripper.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Model {
    /// The 2F-85: 85 mm stroke, 20-150 mm/s, 20-235 N.
    #[default]
    #[serde(rename = "2f-85")]
    TwoF85,
    /// The 2F-140: 140 mm stroke, 30-250 mm/s, 10-125 N.
    #[serde(rename = "2f-140")]
    TwoF140,
}

impl Model {
    /// The opening between the finger pads at the fully-open count, m.
    pub fn stroke_m(self) -> f64 {
        match self {
            Model::TwoF85 => 0.085,
            Model::TwoF140 => 0.140,
        }
    }

    /// The closing speed at rSP 0 and at 255, m/s.
    pub fn speed_range_m_s(self) -> (f64, f64) {
        match self {
            Model::TwoF85 => (0.020, 0.150),
            Model::TwoF140 => (0.030, 0.250),
        }
    }

    /// The grip force at rFR 0 and at 255, N.
    pub fn force_range_n(self) -> (f64, f64) {
        match self {
            Model::TwoF85 => (20.0, 235.0),
            Model::TwoF140 => (10.0, 125.0),
        }
    }

    /// The rSP code for a speed (clamped to the model's range).
    pub fn speed_code(self, speed_m_s: f64) -> u8 {
        code_in(speed_m_s, self.speed_range_m_s())
    }

    /// The rFR code for a force (clamped to the model's range).
    pub fn force_code(self, force_n: f64) -> u8 {
        code_in(force_n, self.force_range_n())
    }

    /// The force an rFR code asks for, N.
    pub fn force_n(self, code: u8) -> f64 {
        let (lo, hi) = self.force_range_n();
        lo + (hi - lo) * f64::from(code) / 255.0
    }
}

impl std::fmt::Display for Model {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Model::TwoF85 => "Robotiq 2F-85",
            Model::TwoF140 => "Robotiq 2F-140",
        })
    }
}

impl std::str::FromStr for Model {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "2f-85" => Ok(Model::TwoF85),
            "2f-140" => Ok(Model::TwoF140),
            _ => Err(format!("{s:?} is not a 2F model: give 2f-85 or 2f-140")),
        }
    }
}

fn code_in(v: f64, (lo, hi): (f64, f64)) -> u8 {
    if v.is_nan() {
        return 0;
    }
    (255.0 * (v - lo) / (hi - lo)).round().clamp(0.0, 255.0) as u8
}

/// The position counts of the fully open and the fully closed fingers (a 2F-85 reports about
/// 3 and 228 rather than 0 and 255): widths map linearly between them.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// gPO with the fingers fully open (the full stroke between the pads).
    pub open_count: u8,
    /// gPO with the fingers closed on nothing (the pads touching).
    pub closed_count: u8,
}

/// A calibration whose counts cannot map a width.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
#[error(
    "open_count {open} must be below closed_count {closed} by at least 50 counts (a 2F reports about 3 and 228): measure them with `condex hw check robotiq --yes`"
)]
pub struct CalibrationError {
    pub open: u8,
    pub closed: u8,
}

impl Calibration {
    /// Checks that the counts span a usable range.
    pub fn validate(&self) -> Result<(), CalibrationError> {
        if u16::from(self.closed_count) < u16::from(self.open_count) + 50 {
            return Err(CalibrationError { open: self.open_count, closed: self.closed_count });
        }
        Ok(())
    }

    /// The width between the pads at a position count, m (0 at or past the closed count).
    pub fn width_m(&self, model: Model, count: u8) -> f64 {
        let span = f64::from(self.closed_count) - f64::from(self.open_count);
        let closed_share = (f64::from(count) - f64::from(self.open_count)) / span;
        (model.stroke_m() * (1.0 - closed_share)).clamp(0.0, model.stroke_m())
    }

    /// The position count for a width (clamped to the stroke): 0 asks for the closed count,
    /// which a closing grasp stops before when it meets an object.
    pub fn count(&self, model: Model, width_m: f64) -> u8 {
        let open_share = if width_m.is_nan() { 0.0 } else { (width_m / model.stroke_m()).clamp(0.0, 1.0) };
        let span = f64::from(self.closed_count) - f64::from(self.open_count);
        (f64::from(self.closed_count) - open_share * span).round().clamp(0.0, 255.0) as u8
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const CAL: Calibration = Calibration { open_count: 3, closed_count: 228 };

    #[test]
    fn widths_map_between_the_calibrated_counts() {
        let m = Model::TwoF85;
        assert_eq!(CAL.width_m(m, 3), 0.085);
        assert_eq!(CAL.width_m(m, 228), 0.0);
        assert_eq!(CAL.width_m(m, 255), 0.0);
        assert_eq!(CAL.width_m(m, 0), 0.085);
        assert!((CAL.width_m(m, 115) - 0.085 * (113.0 / 225.0)).abs() < 1e-12);
        assert_eq!(CAL.count(m, 0.085), 3);
        assert_eq!(CAL.count(m, 0.0), 228);
        assert_eq!(CAL.count(m, 0.2), 3);
        assert_eq!(CAL.count(m, -1.0), 228);
        assert_eq!(CAL.count(m, f64::NAN), 228);
        assert_eq!(Calibration { open_count: 0, closed_count: 255 }.count(Model::TwoF140, 0.070), 128);
    }

    #[test]
    fn speeds_and_forces_map_onto_the_datasheet_ranges() {
        let m = Model::TwoF85;
        assert_eq!((m.speed_code(0.020), m.speed_code(0.150), m.speed_code(1.0), m.speed_code(0.0)), (0, 255, 255, 0));
        assert_eq!((m.force_code(20.0), m.force_code(235.0), m.force_code(f64::NAN)), (0, 255, 0));
        assert_eq!(Model::TwoF140.force_code(67.5), 128);
        assert!((m.force_n(255) - 235.0).abs() < 1e-12);
    }

    #[test]
    fn a_calibration_without_range_is_refused() {
        assert!(CAL.validate().is_ok());
        let e = Calibration { open_count: 200, closed_count: 100 }.validate().unwrap_err();
        assert!(e.to_string().contains("hw check robotiq"), "{e}");
        assert!(Calibration { open_count: 3, closed_count: 40 }.validate().is_err());
    }

    proptest! {
        /// A width goes to a count and back within one count's width.
        #[test]
        fn width_round_trips_within_one_count(open in 0u8..100, span in 50u8..155, w in 0.0f64..0.085) {
            let cal = Calibration { open_count: open, closed_count: open + span };
            let m = Model::TwoF85;
            let back = cal.width_m(m, cal.count(m, w));
            prop_assert!((back - w).abs() <= m.stroke_m() / f64::from(span) / 2.0 + 1e-12);
        }
    }
}
