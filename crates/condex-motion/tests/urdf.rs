//! URDF reading: the shipped file, defaults, and errors that name the file, line, element and
//! attribute.

use condex_motion::urdf::PANDA_URDF;
use condex_motion::{DOF, MotionError, Robot};

fn panda_file() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/robots/panda.urdf")
}

/// The Panda URDF with `from` replaced by `to` (which must occur exactly once).
fn edited(from: &str, to: &str) -> String {
    assert_eq!(PANDA_URDF.matches(from).count(), 1, "`{from}` must occur once in panda.urdf");
    PANDA_URDF.replacen(from, to, 1)
}

fn urdf_error(text: &str) -> (String, u32, String, String) {
    match Robot::from_urdf_str(text, "test.urdf") {
        Err(MotionError::Urdf { file, line, element, message }) => (file, line, element, message),
        Err(other) => panic!("expected a URDF error, got {other}"),
        Ok(_) => panic!("expected a URDF error, parsed fine"),
    }
}

#[test]
fn shipped_file_loads_and_matches_the_embedded_model() {
    let robot = Robot::load(panda_file()).expect("config/robots/panda.urdf is valid");
    let embedded = Robot::panda();
    assert_eq!(robot.limits(), embedded.limits());
    assert_eq!(robot.home(), embedded.home());
    assert_eq!(robot.fk(&robot.home()), embedded.fk(&embedded.home()));
    assert_eq!(robot.name(), "panda");
    let names: Vec<String> = (1..=DOF).map(|i| format!("panda_joint{i}")).collect();
    assert_eq!(robot.joint_names(), names.as_slice());
    assert!(robot.source_name().ends_with("panda.urdf"));
}

#[test]
fn missing_file_is_an_error_naming_it() {
    let error = Robot::load("/nonexistent/arm.urdf").expect_err("no such file");
    assert!(matches!(error, MotionError::ReadUrdf { .. }));
    assert!(error.to_string().contains("/nonexistent/arm.urdf"), "{error}");
}

#[test]
fn missing_attribute_names_joint_element_and_attribute() {
    let text = edited(
        r#"<limit lower="-2.8973" upper="2.8973" velocity="2.175" effort="87"/>
    <condex:limits acceleration="10""#,
        r#"<limit lower="-2.8973" velocity="2.175" effort="87"/>
    <condex:limits acceleration="10""#,
    );
    let (file, line, element, message) = urdf_error(&text);
    assert_eq!(file, "test.urdf");
    assert!(element.contains("panda_joint3") && element.contains("<limit>") && element.contains("`upper`"), "{element}");
    assert!(message.contains("missing"), "{message}");
    let expected_line = text.lines().position(|l| l.contains(r#"<limit lower="-2.8973" velocity"#)).unwrap() as u32 + 1;
    assert_eq!(line, expected_line);
}

#[test]
fn bad_number_names_the_attribute_and_value() {
    let text = edited(r#"<origin xyz="0.0825 0 0""#, r#"<origin xyz="0.0825 zero 0""#);
    let (_, _, element, message) = urdf_error(&text);
    assert!(element.contains("panda_joint4") && element.contains("<origin>") && element.contains("`xyz`"), "{element}");
    assert!(message.contains("\"zero\""), "{message}");

    let text = edited(
        r#"velocity="2.61" effort="12"/>
    <condex:limits acceleration="15""#,
        r#"velocity="fast" effort="12"/>
    <condex:limits acceleration="15""#,
    );
    let (_, _, element, message) = urdf_error(&text);
    assert!(element.contains("panda_joint5") && element.contains("`velocity`"), "{element}: {message}");

    let text = edited(r#"<origin xyz="0 0 0.107" rpy="0 0 0"/>"#, r#"<origin xyz="0 0.107" rpy="0 0 0"/>"#);
    let (_, _, element, message) = urdf_error(&text);
    assert!(element.contains("panda_joint8") && message.contains("2 numbers"), "{element}: {message}");

    let text = edited(r#"acceleration="7.5" jerk="3750""#, r#"acceleration="NaN" jerk="3750""#);
    let (_, _, element, _) = urdf_error(&text);
    assert!(element.contains("panda_joint2") && element.contains("<condex:limits>") && element.contains("`acceleration`"), "{element}");
}

#[test]
fn missing_acceleration_and_jerk_limits_explain_the_extension() {
    let text = edited(r#"<condex:limits acceleration="12.5" jerk="6250"/>"#, "");
    let (_, _, element, message) = urdf_error(&text);
    assert!(element.contains("panda_joint4") && element.contains("<condex:limits>"), "{element}");
    assert!(message.contains("acceleration") && message.contains("urn:condex:motion"), "{message}");
}

#[test]
fn not_xml_reports_the_line() {
    let text = edited("<link name=\"panda_link3\"/>", "<link name=\"panda_link3\">");
    let (_, line, element, message) = urdf_error(&text);
    assert_eq!(element, "XML");
    assert!(line > 1 && message.contains("XML"), "line {line}: {message}");
}

#[test]
fn wrong_chain_shapes_are_errors() {
    // Five revolute joints.
    let six = edited(r#"<joint name="panda_joint7" type="revolute">"#, r#"<joint name="panda_joint7" type="fixed">"#);
    let five = six.replace(r#"<joint name="panda_joint6" type="revolute">"#, r#"<joint name="panda_joint6" type="fixed">"#);
    let (_, _, _, message) = urdf_error(&five);
    assert!(message.contains("5 revolute joints") && message.contains("6 or 7"), "{message}");
    // Six revolute joints are a six-joint arm, whose home then has one number too many.
    let (_, _, element, message) = urdf_error(&six);
    assert!(element.contains("<condex:home>") && message.contains("exactly 6"), "{element}: {message}");
    // A prismatic joint on the chain.
    let text = edited(r#"<joint name="panda_joint7" type="revolute">"#, r#"<joint name="panda_joint7" type="prismatic">"#);
    let (_, _, element, message) = urdf_error(&text);
    assert!(element.contains("panda_joint7") && message.contains("prismatic"), "{element}: {message}");
    // An unknown type.
    let text = edited(r#"<joint name="panda_joint2" type="revolute">"#, r#"<joint name="panda_joint2" type="hinge">"#);
    let (_, _, element, message) = urdf_error(&text);
    assert!(element.contains("panda_joint2") && element.contains("`type`") && message.contains("hinge"), "{message}");
    // A joint to an undeclared link.
    let text = edited(r#"<child link="panda_link5"/>"#, r#"<child link="panda_link55"/>"#);
    let (_, _, element, message) = urdf_error(&text);
    assert!(element.contains("panda_joint5") && message.contains("panda_link55"), "{element}: {message}");
    // A TCP that does not exist.
    let text = edited(r#"tcp="panda_hand_tcp""#, r#"tcp="panda_gripper""#);
    let (_, _, element, message) = urdf_error(&text);
    assert!(element.contains("`tcp`") && message.contains("panda_gripper"), "{element}: {message}");
    // Limits the wrong way round.
    let text = edited(r#"lower="-3.0718" upper="-0.0698""#, r#"lower="-0.0698" upper="-3.0718""#);
    let (_, _, element, _) = urdf_error(&text);
    assert!(element.contains("panda_joint4") && element.contains("`lower`"), "{element}");
    // Home outside the limits.
    let text = edited(r#"positions="0.0 -0.785 0.0 -2.356 0.0 1.571 0.785""#, r#"positions="0.0 -0.785 0.0 0.5 0.0 1.571 0.785""#);
    let (_, _, element, message) = urdf_error(&text);
    assert!(element.contains("<condex:home>") && message.contains("joint 4"), "{element}: {message}");
}

#[test]
fn without_condex_chain_the_tree_decides_and_fk_is_the_same() {
    let text = edited(r#"<condex:chain base="panda_link0" flange="panda_link8" tcp="panda_hand_tcp"/>"#, "");
    let text = text.replacen(r#"<condex:home positions="0.0 -0.785 0.0 -2.356 0.0 1.571 0.785"/>"#, "", 1);
    let robot = Robot::from_urdf_str(&text, "test.urdf").expect("valid without the optional elements");
    let panda = Robot::panda();
    assert_eq!(robot.frame_names(), ("panda_link0", "panda_link7", "panda_hand_tcp"));
    let q = panda.home();
    let (a, b) = (robot.fk(&q), panda.fk(&q));
    assert!((a.translation.vector - b.translation.vector).norm() < 1e-12);
    assert!(a.rotation.angle_to(&b.rotation) < 1e-12);
    // Default home: the middle of each range.
    let limits = robot.limits();
    assert_eq!(robot.home()[3], 0.5 * (limits.position_min[3] + limits.position_max[3]));
}

#[test]
fn branches_off_the_chain_are_ignored() {
    let finger = r#"
  <link name="panda_leftfinger"/>
  <joint name="panda_finger_joint1" type="prismatic">
    <parent link="panda_hand"/>
    <child link="panda_leftfinger"/>
    <origin xyz="0 0 0.0584"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.04" velocity="0.2" effort="20"/>
  </joint>
</robot>"#;
    let text = edited("</robot>", finger);
    let robot = Robot::from_urdf_str(&text, "test.urdf").expect("fingers off the chain are fine");
    assert_eq!(robot.fk(&robot.home()), Robot::panda().fk(&robot.home()));
}
