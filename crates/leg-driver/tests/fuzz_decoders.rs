//! Property-based fuzzing of the two decoders that see outside bytes: the load-cell line parser
//! and the motor reply decoder. `FUZZ_CASES` sets the number of cases (default 20 000 each; the
//! long run in the report used 1 000 000).

use leg_driver::can::CanFrame;
use leg_driver::loadcell::{LineEvent, LineParser, MAX_LINE, parse_line};
use leg_driver::protocol::{MotorProtocol, builtin_motor_models, mit::MitProtocol};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};

fn cases() -> u32 {
    std::env::var("FUZZ_CASES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20_000)
}

#[test]
fn fuzz_load_cell_parser() {
    let mut runner = TestRunner::new(Config {
        cases: cases(),
        ..Config::default()
    });
    let bytes = prop_oneof![
        3 => prop::collection::vec(any::<u8>(), 0..200),
        2 => prop::collection::vec(prop::sample::select(b"0123456789-.\n\rx ".to_vec()), 0..200),
    ];
    runner
        .run(&bytes, |input| {
            let mut p = LineParser::default();
            let mut events = Vec::new();
            for &b in &input {
                if let Some(ev) = p.feed(b) {
                    if let LineEvent::Value(v) = ev {
                        prop_assert!(v.unsigned_abs() < 1_000_000_000_000_000_000);
                    }
                    events.push(ev);
                }
            }
            // The streaming parser sees exactly what the one-shot parser says of each complete
            // line: a reading, garbage, or (past MAX_LINE bytes) overlong; empty lines ignored.
            let mut lines: Vec<&[u8]> = input.split(|&b| b == b'\n').collect();
            lines.pop(); // the unterminated tail is not a line yet
            let expected: Vec<LineEvent> = lines
                .iter()
                .filter(|line| !line.is_empty())
                .map(|line| {
                    if line.len() > MAX_LINE {
                        LineEvent::Overlong
                    } else {
                        parse_line(line).map_or(LineEvent::Garbage, LineEvent::Value)
                    }
                })
                .collect();
            prop_assert_eq!(events, expected);
            Ok(())
        })
        .unwrap();
    println!("load-cell parser: {} cases", cases());
}

#[test]
fn fuzz_reply_decoder() {
    let protos: Vec<MitProtocol> = builtin_motor_models()
        .iter()
        .map(|(_, r, _)| MitProtocol::new(*r))
        .collect();
    let mut runner = TestRunner::new(Config {
        cases: cases(),
        ..Config::default()
    });
    let frame = (any::<u32>(), 0u8..=15, any::<[u8; 8]>());
    runner
        .run(&frame, |(id, len, data)| {
            let f = CanFrame {
                id: id & 0x7ff,
                extended: false,
                len,
                data,
            };
            for p in &protos {
                let r = p.ranges();
                match p.decode_reply(&f) {
                    Ok(rep) => {
                        prop_assert!(len == 6 || len == 8);
                        prop_assert!(
                            rep.position >= r.p_min - 1e-9 && rep.position <= r.p_max + 1e-9
                        );
                        prop_assert!(
                            rep.velocity >= r.v_min - 1e-9 && rep.velocity <= r.v_max + 1e-9
                        );
                        prop_assert!(rep.torque >= r.t_min - 1e-9 && rep.torque <= r.t_max + 1e-9);
                        // Re-encoding a decoded reply gives the same value bytes.
                        let again = p.encode_reply(&rep);
                        prop_assert_eq!(&again.data[..6], &f.data[..6]);
                    }
                    Err(_) => prop_assert!(len != 6 && len != 8),
                }
                let _ = p.decode_command(&f);
                let _ = p.decode_special(&f);
            }
            Ok(())
        })
        .unwrap();
    println!("reply decoder: {} cases", cases());
}

#[test]
fn fuzz_rmdx_reply_decoder() {
    use leg_driver::protocol::rmdx::{self, RmdxProtocol};
    let protos = [
        RmdxProtocol::new(rmdx::RMD_X10_V3_7),
        RmdxProtocol::new(rmdx::RMD_X8_PRO_9),
    ];
    let mut runner = TestRunner::new(Config {
        cases: cases(),
        ..Config::default()
    });
    // Ids near the reply and command ranges half of the time, any 11/29-bit id otherwise.
    let id = prop_oneof![
        1 => any::<u32>(),
        1 => 0x13fu32..=0x262,
    ];
    let cmd = prop_oneof![
        1 => any::<u8>(),
        1 => prop::sample::select(vec![0xA1u8, 0x9C, 0x80, 0x81, 0x64]),
    ];
    let frame = (id, any::<bool>(), 0u8..=15, cmd, any::<[u8; 7]>());
    runner
        .run(&frame, |(id, extended, len, cmd, rest)| {
            let mut data = [0u8; 8];
            data[0] = cmd;
            data[1..].copy_from_slice(&rest);
            let f = CanFrame {
                id: if extended {
                    id & 0x1fff_ffff
                } else {
                    id & 0x7ff
                },
                extended,
                len,
                data,
            };
            for p in &protos {
                let r = p.ranges();
                let reply_id = !f.extended && (0x241..=0x260).contains(&f.id);
                match p.decode_reply(&f) {
                    Ok(rep) => {
                        prop_assert!(reply_id && len == 8 && (cmd == 0xA1 || cmd == 0x9C));
                        prop_assert_eq!(u32::from(rep.motor_id) + 0x240, f.id);
                        prop_assert!(rep.position >= r.p_min && rep.position <= r.p_max);
                        prop_assert!(rep.velocity >= r.v_min && rep.velocity <= r.v_max);
                        prop_assert!(rep.torque >= r.t_min && rep.torque <= r.t_max);
                        prop_assert!(rep.temperature.is_finite() && rep.fault == 0);
                        // Re-encoding gives the same bytes while the current is in range.
                        let iq = i16::from_le_bytes([data[2], data[3]]);
                        if p.torque_to_lsb(p.lsb_to_torque(iq)) == iq {
                            let again = p.encode_reply(&rep);
                            prop_assert_eq!(again.id, f.id);
                            prop_assert_eq!(&again.data[1..], &f.data[1..]);
                        }
                    }
                    Err(_) => {
                        // Only the out-of-range angle or speed of -32768 is refused otherwise.
                        let a = i16::from_le_bytes([data[6], data[7]]);
                        let s = i16::from_le_bytes([data[4], data[5]]);
                        let edge = a == i16::MIN || s == i16::MIN;
                        let valid_shape = reply_id && len == 8 && (cmd == 0xA1 || cmd == 0x9C);
                        prop_assert!(!valid_shape || edge);
                    }
                }
                if let Some((id, _)) = p.decode_command(&f) {
                    prop_assert!((1..=32).contains(&id) && len == 8 && cmd == 0xA1);
                }
                if let Some((id, _)) = p.decode_special(&f) {
                    prop_assert!((1..=32).contains(&id) && len == 8);
                }
                prop_assert_eq!(p.reply_source(&f).is_some(), reply_id);
            }
            Ok(())
        })
        .unwrap();
    println!("rmdx reply decoder: {} cases", cases());
}
