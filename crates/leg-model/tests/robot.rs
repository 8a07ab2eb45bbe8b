//! Robot loading and validation: built-ins, TOML, URDF.

use leg_model::{ModelError, Robot};

const URDF: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../../shared/peer/canine_leg_left.urdf"
);

fn field_of(e: ModelError) -> String {
    match e {
        ModelError::InvalidField { field, .. } => field,
        other => panic!("expected InvalidField, got {other}"),
    }
}

#[test]
fn built_in_robots_are_valid() {
    Robot::seed().validate().unwrap();
    Robot::authors().validate().unwrap();
    assert!((Robot::seed().total_mass() - 3.6).abs() < 1e-12);
    assert!((Robot::authors().total_mass() - 2.009).abs() < 1e-12);
}

#[test]
fn validate_names_the_dotted_field() {
    type Change = fn(&mut Robot);
    let cases: Vec<(&str, Change)> = vec![
        ("thigh.mass", |r| r.thigh.mass = 0.0),
        ("calf.length", |r| r.calf.length = -0.1),
        ("thigh.com", |r| r.thigh.com = 0.3),
        ("calf.inertia", |r| r.calf.inertia = f64::NAN),
        ("base_mass", |r| r.base_mass = f64::INFINITY),
        ("hip.upper", |r| r.hip.upper = r.hip.lower),
        ("knee.peak_torque", |r| r.knee.peak_torque = 1.0),
        ("gains.kd", |r| r.gains.kd = -1.0),
        ("control_period", |r| r.control_period = 0.0),
        ("foot_radius", |r| r.foot_radius = 0.5),
        ("effects.hip_coulomb", |r| r.effects.hip_coulomb = -0.1),
        ("effects.state_delay", |r| r.effects.state_delay = 0.0015),
    ];
    for (field, change) in cases {
        let mut r = Robot::seed();
        change(&mut r);
        assert_eq!(field_of(r.validate().unwrap_err()), field);
    }
    let mut r = Robot::seed();
    r.effects.state_delay = 0.003;
    r.validate().unwrap();
    assert_eq!(r.state_delay_ticks(), 3);
}

#[test]
fn toml_round_trips() {
    let mut r = Robot::seed();
    r.effects.knee_coulomb = 0.4;
    let text = r.to_toml_string().unwrap();
    assert!(
        text.contains("[thigh]") && text.contains("knee_coulomb"),
        "{text}"
    );
    assert_eq!(Robot::from_toml_str(&text).unwrap(), r);
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let path = dir.join("robot.toml");
    r.save_toml(&path).unwrap();
    assert_eq!(Robot::load(path.to_str().unwrap()).unwrap(), r);
}

#[test]
fn toml_errors_name_the_field() {
    let text = Robot::seed().to_toml_string().unwrap();
    let unknown = text.replacen("mass = 0.349", "masss = 0.349", 1);
    let msg = Robot::from_toml_str(&unknown).unwrap_err().to_string();
    assert!(msg.contains("`thigh.masss`"), "{msg}");
    let missing = text.replacen("kp = 70.0\n", "", 1);
    assert_ne!(missing, text);
    let msg = Robot::from_toml_str(&missing).unwrap_err().to_string();
    assert!(msg.contains("`gains.kp`"), "{msg}");
    let top = text.replacen("base_mass = 2.948\n", "", 1);
    let msg = Robot::from_toml_str(&top).unwrap_err().to_string();
    assert!(msg.contains("base_mass"), "{msg}");
    let bad = text.replacen("mass = 0.349", "mass = -0.349", 1);
    let e = Robot::from_toml_str(&bad).unwrap_err();
    assert_eq!(field_of(e), "thigh.mass");
    let effect = text.replacen("knee_coulomb", "knee_colomb", 1);
    assert_ne!(effect, text);
    let msg = Robot::from_toml_str(&effect).unwrap_err().to_string();
    assert!(msg.contains("`effects.knee_colomb`"), "{msg}");
    let msg = Robot::from_toml_file("/nonexistent/robot.toml")
        .unwrap_err()
        .to_string();
    assert!(msg.contains("/nonexistent/robot.toml"), "{msg}");
}

#[test]
fn urdf_equals_authors_robot() {
    let u = Robot::from_urdf_file(URDF).unwrap();
    let a = Robot::authors();
    assert!((u.total_mass() - 2.009).abs() < 1e-9, "{}", u.total_mass());
    let close = |x: f64, y: f64, what: &str| assert!((x - y).abs() < 1e-12, "{what}: {x} vs {y}");
    close(u.base_mass, a.base_mass, "base_mass");
    for (lu, la, n) in [(u.thigh, a.thigh, "thigh"), (u.calf, a.calf, "calf")] {
        close(lu.mass, la.mass, &format!("{n}.mass"));
        close(lu.length, la.length, &format!("{n}.length"));
        close(lu.com, la.com, &format!("{n}.com"));
        close(lu.inertia, la.inertia, &format!("{n}.inertia"));
    }
    close(u.foot_radius, a.foot_radius, "foot_radius");
    let named = Robot {
        name: a.name.clone(),
        ..u.clone()
    };
    // Everything else (joints, gains, period) is taken over exactly.
    assert_eq!(named.hip, a.hip);
    assert_eq!(named.knee, a.knee);
    assert_eq!(named.gains, a.gains);
    assert_eq!(named.control_period, a.control_period);
    assert_eq!(Robot::load(URDF).unwrap(), u);
}

#[test]
fn urdf_merges_fixed_links_with_parallel_axis() {
    // Move upper_leg's inertial origin down the thigh: the merged COM and inertia must follow.
    let text = std::fs::read_to_string(URDF).unwrap();
    let moved = text.replacen(
        "<mass value=\"0.221\"/>",
        "<origin xyz=\"0 0 -0.1\" rpy=\"0 0 0\"/>\n      <mass value=\"0.221\"/>",
        1,
    );
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let path = dir.join("moved.urdf");
    std::fs::write(&path, moved).unwrap();
    let u = Robot::from_urdf_file(&path).unwrap();
    let (m1, m2) = (0.7835, 0.221);
    let com = m2 * 0.1 / (m1 + m2);
    assert!((u.thigh.com - com).abs() < 1e-12);
    let inertia = 0.000940592 + 0.000990817 + m1 * com * com + m2 * (0.1 - com) * (0.1 - com);
    assert!((u.thigh.inertia - inertia).abs() < 1e-12);
    let broken = text.replace("type=\"prismatic\"", "type=\"fixed\"");
    std::fs::write(&path, broken).unwrap();
    let msg = Robot::from_urdf_file(&path).unwrap_err().to_string();
    assert!(msg.contains("prismatic"), "{msg}");
}

#[test]
fn load_specs() {
    assert_eq!(Robot::load("default").unwrap(), Robot::seed());
    assert_eq!(Robot::load("seed").unwrap(), Robot::seed());
    assert_eq!(Robot::load("authors").unwrap(), Robot::authors());
    assert!(Robot::load("robot.json").is_err());
}

#[test]
fn height_range_respects_knee_limit() {
    let r = Robot::seed();
    let (lo, hi) = r.height_range();
    assert!((hi - 0.46).abs() < 1e-12);
    // q2 = -160 deg: h = 2 l cos(80 deg)
    assert!((lo - 0.46 * 80f64.to_radians().cos()).abs() < 1e-12, "{lo}");
}
