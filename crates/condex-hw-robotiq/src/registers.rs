//! The register map of the Robotiq 2F-85 and 2F-140 (Robotiq's instruction manual, "Control"
//! section): three 16-bit command registers from [`COMMAND_ADDRESS`] (the robot output) and
//! three status registers from [`STATUS_ADDRESS`] (the robot input), each register two bytes,
//! the lower-numbered byte in the high half. Pure encoding and decoding, no I/O.

/// The gripper's Modbus slave id, as shipped.
pub const DEFAULT_SLAVE: u8 = 9;
/// The first command register (byte 0: action request), written with function 16.
pub const COMMAND_ADDRESS: u16 = 0x03E8;
/// The first status register (byte 0: gripper status), read with function 4.
pub const STATUS_ADDRESS: u16 = 0x07D0;
/// Command and status are three registers each.
pub const REGISTER_COUNT: u16 = 3;

/// The command registers: what the gripper is asked to do.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Command {
    /// rACT: activate (0 resets the gripper; a rising edge activates it, and clears a major
    /// fault after a reset).
    pub activate: bool,
    /// rGTO: go to the requested position (0 stops the fingers where they are).
    pub go_to: bool,
    /// rPR: the requested position, 0 (open) to 255 (closed).
    pub position: u8,
    /// rSP: the speed, 0 (slowest) to 255 (fastest).
    pub speed: u8,
    /// rFR: the force, 0 (least) to 255 (most).
    pub force: u8,
}

impl Command {
    /// The reset the activation starts with: every register zero.
    pub const RESET: Command = Command { activate: false, go_to: false, position: 0, speed: 0, force: 0 };

    /// The three registers, from [`COMMAND_ADDRESS`].
    pub fn to_registers(self) -> [u16; 3] {
        let action = u8::from(self.activate) | (u8::from(self.go_to) << 3);
        [u16::from(action) << 8, u16::from(self.position), (u16::from(self.speed) << 8) | u16::from(self.force)]
    }

    /// The command the three registers hold (the inverse of [`Command::to_registers`]; the
    /// automatic-release bits and the reserved bytes are ignored).
    pub fn from_registers(r: [u16; 3]) -> Self {
        let action = (r[0] >> 8) as u8;
        Command {
            activate: action & 0x01 != 0,
            go_to: action & 0x08 != 0,
            position: (r[1] & 0xFF) as u8,
            speed: (r[2] >> 8) as u8,
            force: (r[2] & 0xFF) as u8,
        }
    }
}

/// gSTA: the activation state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    /// 0: in reset, or automatic release.
    Reset,
    /// 1: the activation routine runs (the fingers open and close once).
    InProgress,
    /// 2: not used by the 2F grippers.
    Unused,
    /// 3: activation complete.
    Complete,
}

/// gOBJ: where the fingers are (valid while gGTO is set).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObjectStatus {
    /// 0: moving towards the requested position, no object.
    Moving,
    /// 1: stopped on a contact while opening.
    ContactOpening,
    /// 2: stopped on a contact while closing.
    ContactClosing,
    /// 3: at the requested position; no object, or the object was lost.
    AtPosition,
}

impl ObjectStatus {
    /// The fingers stopped on something.
    pub fn object_detected(self) -> bool {
        matches!(self, ObjectStatus::ContactOpening | ObjectStatus::ContactClosing)
    }
}

/// How a fault is cleared (the manual's three classes).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FaultClass {
    /// The LED stays blue: the action waits for the gripper, nothing to clear.
    Priority,
    /// Continuous red: the gripper recovers once the cause is gone.
    Minor,
    /// Blinking red and blue: a reset and a new activation (a rising edge of rACT) are needed.
    Major,
}

/// gFLT: the gripper's fault, by the manual's codes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fault {
    /// 0x05: action delayed, the (re)activation must complete first.
    ActionDelayed,
    /// 0x07: the activation bit must be set before an action.
    NotActivated,
    /// 0x08: maximum operating temperature exceeded.
    OverTemperature,
    /// 0x09: no communication for at least one second.
    NoCommunication,
    /// 0x0A: under the minimum operating voltage.
    UnderVoltage,
    /// 0x0B: automatic release in progress.
    AutomaticReleaseInProgress,
    /// 0x0C: internal fault.
    Internal,
    /// 0x0D: activation fault (something interfered with the fingers).
    ActivationFault,
    /// 0x0E: overcurrent.
    Overcurrent,
    /// 0x0F: automatic release completed.
    AutomaticReleaseCompleted,
    /// A code the manual does not list.
    Unknown(u8),
}

impl Fault {
    /// The fault of a gFLT nibble; `None` for 0 (no fault).
    pub fn from_code(code: u8) -> Option<Self> {
        Some(match code {
            0x00 => return None,
            0x05 => Fault::ActionDelayed,
            0x07 => Fault::NotActivated,
            0x08 => Fault::OverTemperature,
            0x09 => Fault::NoCommunication,
            0x0A => Fault::UnderVoltage,
            0x0B => Fault::AutomaticReleaseInProgress,
            0x0C => Fault::Internal,
            0x0D => Fault::ActivationFault,
            0x0E => Fault::Overcurrent,
            0x0F => Fault::AutomaticReleaseCompleted,
            other => Fault::Unknown(other),
        })
    }

    /// The gFLT code.
    pub fn code(self) -> u8 {
        match self {
            Fault::ActionDelayed => 0x05,
            Fault::NotActivated => 0x07,
            Fault::OverTemperature => 0x08,
            Fault::NoCommunication => 0x09,
            Fault::UnderVoltage => 0x0A,
            Fault::AutomaticReleaseInProgress => 0x0B,
            Fault::Internal => 0x0C,
            Fault::ActivationFault => 0x0D,
            Fault::Overcurrent => 0x0E,
            Fault::AutomaticReleaseCompleted => 0x0F,
            Fault::Unknown(c) => c,
        }
    }

    /// How the fault clears; an unknown code is treated as major.
    pub fn class(self) -> FaultClass {
        match self {
            Fault::ActionDelayed | Fault::NotActivated => FaultClass::Priority,
            Fault::OverTemperature | Fault::NoCommunication => FaultClass::Minor,
            _ => FaultClass::Major,
        }
    }

    /// The manual's words for the fault, and what to do.
    pub fn describe(self) -> &'static str {
        match self {
            Fault::ActionDelayed => "action delayed: the activation must complete first",
            Fault::NotActivated => "the activation bit must be set before an action",
            Fault::OverTemperature => "maximum operating temperature exceeded: wait for the gripper to cool down",
            Fault::NoCommunication => "no communication for at least 1 s",
            Fault::UnderVoltage => "under the minimum operating voltage: check the 24 V supply",
            Fault::AutomaticReleaseInProgress => "automatic release in progress",
            Fault::Internal => "internal fault: power-cycle the gripper, then contact Robotiq support",
            Fault::ActivationFault => "activation fault: check that nothing blocks the fingers",
            Fault::Overcurrent => "overcurrent triggered",
            Fault::AutomaticReleaseCompleted => "automatic release completed",
            Fault::Unknown(_) => "a fault code the manual does not list",
        }
    }
}

impl std::fmt::Display for Fault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "gFLT 0x{:02X} ({})", self.code(), self.describe())
    }
}

/// The status registers: what the gripper reports.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Status {
    /// gACT: the echo of rACT.
    pub activated: bool,
    /// gGTO: the echo of rGTO.
    pub go_to: bool,
    pub activation: Activation,
    pub object: ObjectStatus,
    pub fault: Option<Fault>,
    /// kFLT: the fault nibble of Robotiq's universal controller (0 without one).
    pub controller_fault: u8,
    /// gPR: the echo of the requested position.
    pub position_request: u8,
    /// gPO: where the fingers are, 0 (open) to 255 (closed).
    pub position: u8,
    /// gCU: the motor current, in units of about 10 mA.
    pub current: u8,
}

impl Status {
    /// The status of the three registers from [`STATUS_ADDRESS`]; every value decodes.
    pub fn from_registers(r: [u16; 3]) -> Self {
        let status = (r[0] >> 8) as u8;
        let fault = (r[1] >> 8) as u8;
        Status {
            activated: status & 0x01 != 0,
            go_to: status & 0x08 != 0,
            activation: match (status >> 4) & 0x03 {
                0 => Activation::Reset,
                1 => Activation::InProgress,
                2 => Activation::Unused,
                _ => Activation::Complete,
            },
            object: match status >> 6 {
                0 => ObjectStatus::Moving,
                1 => ObjectStatus::ContactOpening,
                2 => ObjectStatus::ContactClosing,
                _ => ObjectStatus::AtPosition,
            },
            fault: Fault::from_code(fault & 0x0F),
            controller_fault: fault >> 4,
            position_request: (r[1] & 0xFF) as u8,
            position: (r[2] >> 8) as u8,
            current: (r[2] & 0xFF) as u8,
        }
    }

    /// The fingers are moving towards a requested position.
    pub fn moving(&self) -> bool {
        self.go_to && self.object == ObjectStatus::Moving
    }

    /// The fingers stopped where a motion ended: at the requested position, or on an object.
    pub fn motion_done(&self) -> bool {
        self.go_to && self.object != ObjectStatus::Moving
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The register values inside the manual's example frames (function 16 at 0x03E8, three
    /// registers): activation request `01 00 00 00 00 00`, close at full speed and force
    /// `09 00 00 FF FF FF`.
    #[test]
    fn command_registers_match_the_manuals_examples() {
        let activate = Command { activate: true, ..Command::RESET };
        assert_eq!(activate.to_registers(), [0x0100, 0x0000, 0x0000]);
        let close = Command { activate: true, go_to: true, position: 0xFF, speed: 0xFF, force: 0xFF };
        assert_eq!(close.to_registers(), [0x0900, 0x00FF, 0xFFFF]);
        assert_eq!(Command::RESET.to_registers(), [0, 0, 0]);
    }

    /// The register contents of the manual's example answers to a status read (its RTU
    /// examples, CRC included, are checked against the gripper model in the tests of
    /// `scripts/robotiq-sim`): `31 00` once the activation is complete; `39 00 00 FF 0E 0A`
    /// while a grip runs (requested 0xFF, at 0x0E, 100 mA); `F9 00 00 00 0D 00` once an opening
    /// is done (at the requested position, 0x0D).
    #[test]
    fn status_registers_decode_as_the_manual_reads_them() {
        let s = Status::from_registers([0x3100, 0x0000, 0x0000]);
        assert!(s.activated && !s.go_to);
        assert_eq!(s.activation, Activation::Complete);
        assert_eq!(s.fault, None);
        let s = Status::from_registers([0x3900, 0x00FF, 0x0E0A]);
        assert!(s.activated && s.go_to && s.moving() && !s.motion_done());
        assert_eq!((s.object, s.position_request, s.position, s.current), (ObjectStatus::Moving, 0xFF, 0x0E, 0x0A));
        let s = Status::from_registers([0xF900, 0x0000, 0x0D00]);
        assert!(s.motion_done() && !s.object.object_detected());
        assert_eq!((s.object, s.position), (ObjectStatus::AtPosition, 0x0D));
        let s = Status::from_registers([0xB900, 0x0E00, 0x0003]);
        assert_eq!(s.fault, Some(Fault::Overcurrent));
        assert_eq!(s.fault.unwrap().class(), FaultClass::Major);
        assert_eq!(s.object, ObjectStatus::ContactClosing);
        assert!(s.object.object_detected());
        assert_eq!(s.current, 3);
    }

    #[test]
    fn fault_codes_round_trip_and_name_themselves() {
        for code in 1..=0x0F {
            let f = Fault::from_code(code).unwrap();
            assert_eq!(f.code(), code);
            assert!(f.to_string().contains(&format!("0x{code:02X}")), "{f}");
        }
        assert_eq!(Fault::from_code(0x07).unwrap().class(), FaultClass::Priority);
        assert_eq!(Fault::from_code(0x08).unwrap().class(), FaultClass::Minor);
        assert_eq!(Fault::from_code(0x03), Some(Fault::Unknown(3)));
    }

    proptest! {
        #[test]
        fn any_command_round_trips(activate: bool, go_to: bool, position: u8, speed: u8, force: u8) {
            let c = Command { activate, go_to, position, speed, force };
            prop_assert_eq!(Command::from_registers(c.to_registers()), c);
        }

        /// Every status the line can carry decodes, and re-encodes the fields it holds.
        #[test]
        fn any_status_decodes(r0: u16, r1: u16, r2: u16) {
            let s = Status::from_registers([r0, r1, r2]);
            prop_assert_eq!(s.position, (r2 >> 8) as u8);
            prop_assert_eq!(s.current, (r2 & 0xFF) as u8);
            prop_assert_eq!(s.position_request, (r1 & 0xFF) as u8);
            prop_assert_eq!(s.fault.map_or(0, Fault::code), ((r1 >> 8) & 0x0F) as u8);
        }
    }
}
