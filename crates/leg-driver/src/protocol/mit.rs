//! The MIT Mini Cheetah actuator protocol (Ben Katz's motor controller firmware; also the "MIT
//! mode" of CubeMars/T-Motor AK actuators).
//!
//! Command, 8 bytes, to CAN id = motor id: position 16 bit, velocity 12, kp 12, kd 12,
//! feed-forward torque 12, big-endian bit packing:
//! `[p15..8][p7..0][v11..4][v3..0 kp11..8][kp7..0][kd11..4][kd3..0 t11..8][t7..0]`.
//! Each value `x` in `[min, max]` maps to `round_down((x - min) (2^bits - 1) / (max - min))`.
//!
//! Reply, 6 bytes (8 on AK firmware, which adds temperature and an error code), from the
//! controller: `[id][p15..8][p7..0][v11..4][v3..0 i11..8][i7..0]` (`[temp+40][error]`).
//!
//! Special frames: `FF FF FF FF FF FF FF FC` enter motor mode, `.. FD` exit motor mode,
//! `.. FE` set the current position as zero.

use super::{DecodeError, MotorCommand, MotorProtocol, MotorRanges, MotorReply, Special};
use crate::can::CanFrame;

/// Map `x` in `[min, max]` to an unsigned integer of `bits` bits (clamped; NaN maps to the
/// midpoint so a bad value never becomes an extreme command).
pub fn float_to_uint(x: f64, min: f64, max: f64, bits: u32) -> u32 {
    let full = ((1u32 << bits) - 1) as f64;
    let x = if x.is_nan() { 0.5 * (min + max) } else { x };
    // A tiny fraction of a step keeps decode-then-encode exact despite rounding.
    let v = ((x.clamp(min, max) - min) * full / (max - min) + 1e-7).floor();
    v.clamp(0.0, full) as u32
}

/// Inverse of [`float_to_uint`].
pub fn uint_to_float(v: u32, min: f64, max: f64, bits: u32) -> f64 {
    let full = ((1u32 << bits) - 1) as f64;
    f64::from(v) * (max - min) / full + min
}

/// The MIT protocol with the ranges of one motor model.
#[derive(Debug, Clone, Copy)]
pub struct MitProtocol {
    ranges: MotorRanges,
}

impl MitProtocol {
    /// The protocol for a motor with these ranges.
    pub fn new(ranges: MotorRanges) -> Self {
        Self { ranges }
    }
}

const SPECIAL_PREFIX: [u8; 7] = [0xff; 7];

impl MotorProtocol for MitProtocol {
    fn name(&self) -> &'static str {
        "mit"
    }

    fn encode_command(&self, id: u8, cmd: &MotorCommand) -> CanFrame {
        let r = &self.ranges;
        let p = float_to_uint(cmd.p_des, r.p_min, r.p_max, 16);
        let v = float_to_uint(cmd.v_des, r.v_min, r.v_max, 12);
        let kp = float_to_uint(cmd.kp, 0.0, r.kp_max, 12);
        let kd = float_to_uint(cmd.kd, 0.0, r.kd_max, 12);
        let t = float_to_uint(cmd.t_ff, r.t_min, r.t_max, 12);
        let data = [
            (p >> 8) as u8,
            (p & 0xff) as u8,
            (v >> 4) as u8,
            (((v & 0xf) << 4) | (kp >> 8)) as u8,
            (kp & 0xff) as u8,
            (kd >> 4) as u8,
            (((kd & 0xf) << 4) | (t >> 8)) as u8,
            (t & 0xff) as u8,
        ];
        CanFrame::new(u32::from(id), &data)
    }

    fn encode_special(&self, id: u8, special: Special) -> CanFrame {
        let last = match special {
            Special::Enable => 0xfc,
            Special::Disable => 0xfd,
            Special::SetZero => 0xfe,
        };
        let mut data = [0xffu8; 8];
        data[7] = last;
        CanFrame::new(u32::from(id), &data)
    }

    fn decode_reply(&self, frame: &CanFrame) -> Result<MotorReply, DecodeError> {
        if frame.len != 6 && frame.len != 8 {
            return Err(DecodeError::BadLength(frame.len));
        }
        let d = &frame.data;
        let r = &self.ranges;
        let p = (u32::from(d[1]) << 8) | u32::from(d[2]);
        let v = (u32::from(d[3]) << 4) | (u32::from(d[4]) >> 4);
        let i = ((u32::from(d[4]) & 0xf) << 8) | u32::from(d[5]);
        let (temperature, fault) = if frame.len == 8 {
            (f64::from(d[6]) - 40.0, d[7])
        } else {
            (f64::NAN, 0)
        };
        Ok(MotorReply {
            motor_id: d[0],
            position: uint_to_float(p, r.p_min, r.p_max, 16),
            velocity: uint_to_float(v, r.v_min, r.v_max, 12),
            torque: uint_to_float(i, r.t_min, r.t_max, 12),
            temperature,
            fault,
        })
    }

    fn decode_command(&self, frame: &CanFrame) -> Option<(u8, MotorCommand)> {
        if frame.len != 8 || frame.data[..7] == SPECIAL_PREFIX {
            return None;
        }
        let d = &frame.data;
        let r = &self.ranges;
        let p = (u32::from(d[0]) << 8) | u32::from(d[1]);
        let v = (u32::from(d[2]) << 4) | (u32::from(d[3]) >> 4);
        let kp = ((u32::from(d[3]) & 0xf) << 8) | u32::from(d[4]);
        let kd = (u32::from(d[5]) << 4) | (u32::from(d[6]) >> 4);
        let t = ((u32::from(d[6]) & 0xf) << 8) | u32::from(d[7]);
        Some((
            (frame.id & 0xff) as u8,
            MotorCommand {
                p_des: uint_to_float(p, r.p_min, r.p_max, 16),
                v_des: uint_to_float(v, r.v_min, r.v_max, 12),
                kp: uint_to_float(kp, 0.0, r.kp_max, 12),
                kd: uint_to_float(kd, 0.0, r.kd_max, 12),
                t_ff: uint_to_float(t, r.t_min, r.t_max, 12),
            },
        ))
    }

    fn decode_special(&self, frame: &CanFrame) -> Option<(u8, Special)> {
        if frame.len != 8 || frame.data[..7] != SPECIAL_PREFIX {
            return None;
        }
        let s = match frame.data[7] {
            0xfc => Special::Enable,
            0xfd => Special::Disable,
            0xfe => Special::SetZero,
            _ => return None,
        };
        Some(((frame.id & 0xff) as u8, s))
    }

    fn encode_reply(&self, reply: &MotorReply) -> CanFrame {
        let r = &self.ranges;
        let p = float_to_uint(reply.position, r.p_min, r.p_max, 16);
        let v = float_to_uint(reply.velocity, r.v_min, r.v_max, 12);
        let i = float_to_uint(reply.torque, r.t_min, r.t_max, 12);
        let mut data = [
            reply.motor_id,
            (p >> 8) as u8,
            (p & 0xff) as u8,
            (v >> 4) as u8,
            (((v & 0xf) << 4) | (i >> 8)) as u8,
            (i & 0xff) as u8,
            0,
            0,
        ];
        let len = if reply.fault != 0 || reply.temperature.is_finite() {
            let temp = if reply.temperature.is_finite() {
                (reply.temperature + 40.0).clamp(0.0, 255.0) as u8
            } else {
                0
            };
            data[6] = temp;
            data[7] = reply.fault;
            8
        } else {
            6
        };
        // Replies go to the host (id 0) with the motor id in the first byte.
        CanFrame::new(0, &data[..len])
    }

    fn command_target(&self, frame: &CanFrame) -> Option<u8> {
        // Commands and specials go to CAN id = motor id.
        u8::try_from(frame.id).ok()
    }

    fn reply_source(&self, frame: &CanFrame) -> Option<u8> {
        // Replies all go to the host id; the motor id is the first payload byte.
        (frame.len > 0).then_some(frame.data[0])
    }

    fn motor_side_gains(&self) -> bool {
        true
    }

    fn ranges(&self) -> &MotorRanges {
        &self.ranges
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::builtin_motor_models;

    fn proto() -> MitProtocol {
        MitProtocol::new(builtin_motor_models()[1].1)
    }

    #[test]
    fn command_round_trips_within_quantisation() {
        let p = proto();
        let cmd = MotorCommand {
            p_des: 1.234,
            v_des: -3.5,
            kp: 70.0,
            kd: 2.5,
            t_ff: -7.25,
        };
        let f = p.encode_command(2, &cmd);
        assert_eq!(f.id, 2);
        assert_eq!(f.len, 8);
        let (id, back) = p.decode_command(&f).unwrap();
        assert_eq!(id, 2);
        assert!((back.p_des - cmd.p_des).abs() <= 25.0 / 65535.0);
        assert!((back.v_des - cmd.v_des).abs() <= 130.0 / 4095.0);
        assert!((back.kp - cmd.kp).abs() <= 500.0 / 4095.0);
        assert!((back.kd - cmd.kd).abs() <= 5.0 / 4095.0);
        assert!((back.t_ff - cmd.t_ff).abs() <= 36.0 / 4095.0);
    }

    #[test]
    fn known_bytes_of_the_zero_command() {
        // p = 0 -> 32767 = 0x7fff; v = 0 -> 2047 = 0x7ff; kp = kd = 0; t = 0 -> 0x7ff.
        let f = proto().encode_command(1, &MotorCommand::default());
        assert_eq!(f.data, [0x7f, 0xff, 0x7f, 0xf0, 0x00, 0x00, 0x07, 0xff]);
    }

    #[test]
    fn known_bytes_of_a_command_with_every_field_distinct() {
        // Mini Cheetah ranges: p in [-12.5, 12.5] (16 bit), v in [-65, 65], kp in [0, 500],
        // kd in [0, 5], t in [-18, 18] (12 bit); each field floor((x - min) (2^n - 1) / span):
        // p 1.0 -> 35388 = 0x8a3c, v -3.0 -> 1953 = 0x7a1, kp 100 -> 819 = 0x333,
        // kd 2.0 -> 1638 = 0x666, t 4.5 -> 2559 = 0x9ff. A swap of kp and kd, or of v and t,
        // in both encoder and decoder changes these bytes.
        let p = proto();
        let cmd = MotorCommand {
            p_des: 1.0,
            v_des: -3.0,
            kp: 100.0,
            kd: 2.0,
            t_ff: 4.5,
        };
        let f = p.encode_command(5, &cmd);
        assert_eq!(f.id, 5);
        assert_eq!(f.data, [0x8a, 0x3c, 0x7a, 0x13, 0x33, 0x66, 0x69, 0xff]);
        let (_, back) = p.decode_command(&f).unwrap();
        assert_eq!(back.p_des, 35388.0 * 25.0 / 65535.0 - 12.5);
        assert_eq!(back.v_des, 1953.0 * 130.0 / 4095.0 - 65.0);
        assert_eq!(back.kp, 819.0 * 500.0 / 4095.0);
        assert_eq!(back.kd, 1638.0 * 5.0 / 4095.0);
        assert_eq!(back.t_ff, 2559.0 * 36.0 / 4095.0 - 18.0);
    }

    #[test]
    fn known_bytes_of_a_reply() {
        // Motor 2 at -0.75 rad -> 30801 = 0x7851, 10 rad/s -> 2362 = 0x93a, -2.25 N m ->
        // 1791 = 0x6ff: `[id][p15..8][p7..0][v11..4][v3..0 i11..8][i7..0]`.
        let p = proto();
        let bytes = [0x02, 0x78, 0x51, 0x93, 0xa6, 0xff];
        let f = p.encode_reply(&MotorReply {
            motor_id: 2,
            position: -0.75,
            velocity: 10.0,
            torque: -2.25,
            temperature: f64::NAN,
            fault: 0,
        });
        assert_eq!(f.payload(), bytes);
        let r = p.decode_reply(&CanFrame::new(0, &bytes)).unwrap();
        assert_eq!(r.motor_id, 2);
        assert_eq!(r.position, 30801.0 * 25.0 / 65535.0 - 12.5);
        assert_eq!(r.velocity, 2362.0 * 130.0 / 4095.0 - 65.0);
        assert_eq!(r.torque, 1791.0 * 36.0 / 4095.0 - 18.0);
    }

    #[test]
    fn out_of_range_and_nan_values_clamp() {
        let p = proto();
        let f = p.encode_command(
            1,
            &MotorCommand {
                p_des: 1e9,
                v_des: f64::NAN,
                kp: -5.0,
                kd: 1e9,
                t_ff: -1e9,
            },
        );
        let (_, c) = p.decode_command(&f).unwrap();
        assert_eq!(c.p_des, 12.5);
        assert!(c.v_des.abs() < 0.05);
        assert_eq!(c.kp, 0.0);
        assert_eq!(c.kd, 5.0);
        assert_eq!(c.t_ff, -18.0);
    }

    #[test]
    fn specials_and_replies() {
        let p = proto();
        let en = p.encode_special(3, Special::Enable);
        assert_eq!(en.data, [0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xfc]);
        assert_eq!(p.decode_special(&en), Some((3, Special::Enable)));
        assert_eq!(p.decode_command(&en), None);
        assert_eq!(
            p.decode_special(&p.encode_special(3, Special::Disable)),
            Some((3, Special::Disable))
        );
        let reply = MotorReply {
            motor_id: 3,
            position: -0.5,
            velocity: 2.0,
            torque: 4.0,
            temperature: f64::NAN,
            fault: 0,
        };
        let f = p.encode_reply(&reply);
        assert_eq!(f.len, 6);
        let back = p.decode_reply(&f).unwrap();
        assert_eq!(back.motor_id, 3);
        assert!((back.position + 0.5).abs() < 1e-3);
        assert!((back.velocity - 2.0).abs() < 0.05);
        assert!((back.torque - 4.0).abs() < 0.01);
        let faulty = p.encode_reply(&MotorReply { fault: 7, ..reply });
        assert_eq!(faulty.len, 8);
        assert_eq!(p.decode_reply(&faulty).unwrap().fault, 7);
        assert_eq!(
            p.decode_reply(&CanFrame::new(0, &[1, 2, 3])),
            Err(DecodeError::BadLength(3))
        );
    }

    #[test]
    fn every_code_decodes_and_re_encodes_to_itself() {
        // Decode-then-encode is exact for every code of every field of every built-in MIT
        // model: the guard re-encodes what it decoded and must send the same frame.
        let mit = builtin_motor_models()
            .into_iter()
            .filter(|(_, _, about)| !about.contains("rmdx"));
        for (name, r, _) in mit {
            let fields = [
                (r.p_min, r.p_max, 16),
                (r.v_min, r.v_max, 12),
                (0.0, r.kp_max, 12),
                (0.0, r.kd_max, 12),
                (r.t_min, r.t_max, 12),
            ];
            for (lo, hi, bits) in fields {
                for k in 0..(1u32 << bits) {
                    let x = uint_to_float(k, lo, hi, bits);
                    assert_eq!(
                        float_to_uint(x, lo, hi, bits),
                        k,
                        "{name}: {k} of {bits} bits"
                    );
                }
                assert_eq!(uint_to_float(0, lo, hi, bits), lo);
                assert_eq!(uint_to_float((1 << bits) - 1, lo, hi, bits), hi);
                assert_eq!(float_to_uint(hi, lo, hi, bits), (1 << bits) - 1);
                assert_eq!(float_to_uint(lo, lo, hi, bits), 0);
            }
        }
        let p = proto();
        for data in [
            [0x00u8; 8],
            [0x12, 0x34, 0x56, 0x78, 0x9a, 0xbc, 0xde, 0xf0],
            [0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xfe, 0xfc],
            [0x80, 0x01, 0x7f, 0xf8, 0x01, 0x00, 0x1f, 0xfe],
        ] {
            let f = CanFrame::new(4, &data);
            let (id, c) = p.decode_command(&f).unwrap();
            assert_eq!(id, 4);
            assert_eq!(p.encode_command(id, &c).data, data);
        }
        for data in [
            [9u8, 0x00, 0x00, 0x00, 0x00, 0x00],
            [9, 0xab, 0xcd, 0xef, 0x12, 0x34],
        ] {
            let r = p.decode_reply(&CanFrame::new(0, &data)).unwrap();
            assert_eq!(p.encode_reply(&r).payload(), data);
        }
    }

    #[test]
    fn a_nan_field_encodes_to_the_middle_of_its_range() {
        // kp and kd ranges start at 0, so their midpoint is not 0.
        let p = proto();
        let f = p.encode_command(
            1,
            &MotorCommand {
                p_des: f64::NAN,
                v_des: f64::NAN,
                kp: f64::NAN,
                kd: f64::NAN,
                t_ff: f64::NAN,
            },
        );
        // floor(0.5 (2^n - 1)): 32767 = 0x7fff, 2047 = 0x7ff in every field.
        assert_eq!(f.data, [0x7f, 0xff, 0x7f, 0xf7, 0xff, 0x7f, 0xf7, 0xff]);
        let (_, c) = p.decode_command(&f).unwrap();
        assert_eq!(c.kp, 2047.0 * 500.0 / 4095.0);
        assert_eq!(c.kd, 2047.0 * 5.0 / 4095.0);
    }

    #[test]
    fn an_eight_byte_reply_carries_temperature_and_error() {
        let p = proto();
        let reply = MotorReply {
            motor_id: 6,
            position: 0.0,
            velocity: 0.0,
            torque: 0.0,
            temperature: 35.0,
            fault: 0,
        };
        // `[temp + 40][error]` after the six bytes: 35 degC -> 75.
        let f = p.encode_reply(&reply);
        assert_eq!((f.id, f.len), (0, 8));
        assert_eq!(&f.data[..], &[6, 0x7f, 0xff, 0x7f, 0xf7, 0xff, 75, 0]);
        let back = p.decode_reply(&f).unwrap();
        assert_eq!((back.temperature, back.fault), (35.0, 0));
        // Out of the byte's range the temperature saturates; unknown with a fault is 0 (-40).
        for (t, byte) in [(-100.0, 0u8), (300.0, 255), (f64::NAN, 0)] {
            let f = p.encode_reply(&MotorReply {
                temperature: t,
                fault: 9,
                ..reply
            });
            assert_eq!((f.len, f.data[6], f.data[7]), (8, byte, 9), "{t}");
            let back = p.decode_reply(&f).unwrap();
            assert_eq!(back.temperature, f64::from(byte) - 40.0);
            assert_eq!(back.fault, 9);
        }
        // A six-byte reply has neither: temperature unknown, no fault.
        let short = p.decode_reply(&CanFrame::new(0, &f.data[..6])).unwrap();
        assert!(short.temperature.is_nan());
        assert_eq!(short.fault, 0);
        for len in [0, 5, 7] {
            assert_eq!(
                p.decode_reply(&CanFrame::new(0, &[0u8; 8][..len])),
                Err(DecodeError::BadLength(len as u8))
            );
        }
    }

    #[test]
    fn only_eight_byte_frames_decode_and_specials_need_the_whole_prefix() {
        let p = proto();
        let cmd = p.encode_command(2, &MotorCommand::default());
        assert_eq!(p.decode_command(&CanFrame::new(2, &cmd.data[..7])), None);
        assert_eq!(p.decode_special(&cmd), None);
        // A command whose last byte looks like a special's is still a command.
        let mut data = cmd.data;
        data[7] = 0xfc;
        let looks = CanFrame::new(2, &data);
        assert_eq!(p.decode_special(&looks), None);
        assert!(p.decode_command(&looks).is_some());
        // Seven 0xff bytes and an unknown last byte, or a short frame of 0xff, are neither.
        let unknown = CanFrame::new(2, &[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x12]);
        assert_eq!(p.decode_special(&unknown), None);
        assert_eq!(p.decode_command(&unknown), None);
        assert_eq!(p.decode_special(&CanFrame::new(2, &[0xff; 7])), None);
        let zero = p.encode_special(0x42, Special::SetZero);
        assert_eq!(zero.id, 0x42);
        assert_eq!(zero.data[7], 0xfe);
        assert_eq!(p.decode_special(&zero), Some((0x42, Special::SetZero)));
        assert_eq!(p.encode_special(3, Special::Disable).data[7], 0xfd);
        // Only the low byte of the CAN id is the motor id.
        let wide = CanFrame::new(0x1a5, &cmd.data);
        assert_eq!(p.decode_command(&wide).map(|(id, _)| id), Some(0xa5));
        let wide_special = CanFrame::new(0x1a5, &zero.data);
        assert_eq!(
            p.decode_special(&wide_special),
            Some((0xa5, Special::SetZero))
        );
    }

    #[test]
    fn routing_names_and_ranges() {
        let p = proto();
        assert_eq!(p.name(), "mit");
        assert!(p.motor_side_gains());
        assert_eq!(*p.ranges(), builtin_motor_models()[1].1);
        // Commands go to CAN id = motor id; an id that is no motor id targets none.
        assert_eq!(
            p.command_target(&p.encode_command(7, &MotorCommand::default())),
            Some(7)
        );
        assert_eq!(p.command_target(&CanFrame::new(0x107, &[0; 8])), None);
        // Replies name their motor in the first byte; an empty frame names none.
        let reply = p.encode_reply(&MotorReply {
            motor_id: 9,
            position: 0.0,
            velocity: 0.0,
            torque: 0.0,
            temperature: f64::NAN,
            fault: 0,
        });
        assert_eq!(p.reply_source(&reply), Some(9));
        assert_eq!(p.reply_source(&CanFrame::new(0, &[])), None);
    }
}
