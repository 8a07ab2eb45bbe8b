//! An in-process CAN bus: two endpoints joined by lock-free single-producer single-consumer
//! queues, with fault injection on each direction (drop, delay, duplicate, corrupt, wrong id,
//! error frames) and a shared bus-off switch. Sending wakes a receiver parked in
//! [`CanBus::recv_timeout`]. Nothing allocates after construction.

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::thread::Thread;
use std::time::Duration;

use super::{BusState, CAN_ERR_BUSERROR, CanBus, CanError, CanFrame};
use crate::rt::now_ns;

/// Fault injection for one direction of the mock bus. Probabilities are in parts per million
/// of sent frames; all fields can be changed while the bus runs.
#[derive(Debug, Default)]
pub struct Faults {
    /// Frames silently lost, ppm.
    pub drop_ppm: AtomicU32,
    /// Frames delivered twice, ppm.
    pub duplicate_ppm: AtomicU32,
    /// Frames with one payload bit flipped, ppm.
    pub corrupt_ppm: AtomicU32,
    /// Which payload bits a corruption may flip: bit `8 k + b` is bit `b` (LSB 0) of payload
    /// byte `k`; 0 means any bit of the frame's payload.
    pub corrupt_bits: AtomicU64,
    /// Frames whose payload is cut to a random shorter length, ppm.
    pub truncate_ppm: AtomicU32,
    /// Frames delivered with a different identifier, ppm.
    pub wrong_id_ppm: AtomicU32,
    /// Frames held back by `delay_us`, ppm.
    pub delay_ppm: AtomicU32,
    /// Delay of the frames picked by `delay_ppm`, microseconds.
    pub delay_us: AtomicU32,
    /// An error frame (bus error class) is delivered before the frame, ppm.
    pub error_frame_ppm: AtomicU32,
    /// Error frames still to deliver at the receiver (injected on demand).
    pub pending_error_frames: AtomicU32,
    /// Drop every frame (a silent sender).
    pub silent: AtomicBool,
    /// Frames dropped so far (by `drop_ppm` or `silent`).
    pub dropped: AtomicU64,
    /// Frames altered so far (duplicated, corrupted, truncated, re-addressed or delayed).
    pub altered: AtomicU64,
    /// Frames corrupted so far (one bit flipped).
    pub corrupted: AtomicU64,
    /// Frames delayed so far.
    pub delayed: AtomicU64,
    /// Frames duplicated so far.
    pub duplicated: AtomicU64,
}

/// Index of the `k`-th set bit of `mask` (`k < mask.count_ones()`).
fn nth_set_bit(mut mask: u64, k: u32) -> u32 {
    for _ in 0..k {
        mask &= mask - 1;
    }
    mask.trailing_zeros()
}

impl Faults {
    /// Set a probability field from a fraction in 0..=1.
    pub fn set(field: &AtomicU32, fraction: f64) {
        field.store(
            (fraction.clamp(0.0, 1.0) * 1e6).round() as u32,
            Ordering::Relaxed,
        );
    }

    /// Queue `n` error frames for the receiver of this direction.
    pub fn inject_error_frames(&self, n: u32) {
        self.pending_error_frames.fetch_add(n, Ordering::Relaxed);
    }
}

/// State shared by both ends: the bus-off switch.
#[derive(Debug, Default)]
pub struct BusShared {
    /// While true, both ends are bus-off: sends fail and receives report [`CanError::BusOff`].
    pub bus_off: AtomicBool,
}

#[derive(Clone, Copy)]
struct Item {
    frame: CanFrame,
    deliver_at_ns: u64,
}

#[derive(Default)]
struct Waker {
    thread: OnceLock<Thread>,
}

impl Waker {
    fn wake(&self) {
        if let Some(t) = self.thread.get() {
            t.unpark();
        }
    }
}

/// One end of the mock bus.
pub struct MockBus {
    tx: rtrb::Producer<Item>,
    rx: rtrb::Consumer<Item>,
    out_faults: Arc<Faults>,
    in_faults: Arc<Faults>,
    shared: Arc<BusShared>,
    me: Arc<Waker>,
    peer: Arc<Waker>,
    rng: u64,
}

/// The handles a test uses to inject faults into a [`mock_pair`].
#[derive(Clone)]
pub struct MockControl {
    /// Faults on frames sent by end `a` (host -> motors).
    pub a_to_b: Arc<Faults>,
    /// Faults on frames sent by end `b` (motors -> host).
    pub b_to_a: Arc<Faults>,
    /// The shared bus state.
    pub shared: Arc<BusShared>,
}

/// Two connected ends with room for `capacity` frames in flight in each direction.
pub fn mock_pair(capacity: usize, seed: u64) -> (MockBus, MockBus, MockControl) {
    let (tx_ab, rx_ab) = rtrb::RingBuffer::new(capacity);
    let (tx_ba, rx_ba) = rtrb::RingBuffer::new(capacity);
    let a_to_b = Arc::new(Faults::default());
    let b_to_a = Arc::new(Faults::default());
    let shared = Arc::new(BusShared::default());
    let wa = Arc::new(Waker::default());
    let wb = Arc::new(Waker::default());
    let a = MockBus {
        tx: tx_ab,
        rx: rx_ba,
        out_faults: a_to_b.clone(),
        in_faults: b_to_a.clone(),
        shared: shared.clone(),
        me: wa.clone(),
        peer: wb.clone(),
        rng: seed | 1,
    };
    let b = MockBus {
        tx: tx_ba,
        rx: rx_ab,
        out_faults: b_to_a.clone(),
        in_faults: a_to_b.clone(),
        shared: shared.clone(),
        me: wb,
        peer: wa,
        rng: (seed ^ 0x9e37_79b9_7f4a_7c15) | 1,
    };
    (
        a,
        b,
        MockControl {
            a_to_b,
            b_to_a,
            shared,
        },
    )
}

impl MockBus {
    /// Register the calling thread as the one that waits in `recv_timeout` on this end (call
    /// once before the loop starts so the first wait does not allocate).
    pub fn bind_current_thread(&self) {
        let _ = self.me.thread.set(std::thread::current());
    }

    fn next_u32(&mut self) -> u32 {
        // xorshift64*
        let mut x = self.rng;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.rng = x;
        (x.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 32) as u32
    }

    fn hit(&mut self, ppm: &AtomicU32) -> bool {
        let p = ppm.load(Ordering::Relaxed);
        p > 0 && self.next_u32() % 1_000_000 < p
    }

    fn push(&mut self, item: Item) -> Result<(), CanError> {
        self.tx.push(item).map_err(|_| CanError::TxFull)
    }
}

impl CanBus for MockBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        if self.shared.bus_off.load(Ordering::Relaxed) {
            return Err(CanError::BusOff);
        }
        let f = self.out_faults.clone();
        if f.silent.load(Ordering::Relaxed) || self.hit(&f.drop_ppm) {
            f.dropped.fetch_add(1, Ordering::Relaxed);
            return Ok(());
        }
        if self.hit(&f.error_frame_ppm) {
            f.inject_error_frames(1);
        }
        let mut out = *frame;
        let mut deliver_at_ns = 0;
        let mut altered = false;
        if self.hit(&f.corrupt_ppm) && out.len > 0 {
            let n = u32::from(out.len) * 8;
            let in_frame = if n >= 64 { u64::MAX } else { (1u64 << n) - 1 };
            let mask = match f.corrupt_bits.load(Ordering::Relaxed) {
                0 => in_frame,
                m => m & in_frame,
            };
            if mask != 0 {
                let bit = nth_set_bit(mask, self.next_u32() % mask.count_ones());
                out.data[(bit / 8) as usize] ^= 1 << (bit % 8);
                f.corrupted.fetch_add(1, Ordering::Relaxed);
                altered = true;
            }
        }
        if self.hit(&f.truncate_ppm) && out.len > 0 {
            let len = (self.next_u32() % u32::from(out.len)) as u8;
            for b in &mut out.data[usize::from(len)..] {
                *b = 0;
            }
            out.len = len;
            altered = true;
        }
        if self.hit(&f.wrong_id_ppm) {
            out.id = (out.id + 1 + self.next_u32() % 0x7fe) & 0x7ff;
            if out.len > 0 {
                out.data[0] = out.data[0].wrapping_add(1 + (self.next_u32() % 200) as u8);
            }
            altered = true;
        }
        if self.hit(&f.delay_ppm) {
            deliver_at_ns = now_ns() + u64::from(f.delay_us.load(Ordering::Relaxed)) * 1000;
            f.delayed.fetch_add(1, Ordering::Relaxed);
            altered = true;
        }
        let duplicate = self.hit(&f.duplicate_ppm);
        if duplicate {
            f.duplicated.fetch_add(1, Ordering::Relaxed);
        }
        if altered || duplicate {
            f.altered.fetch_add(1, Ordering::Relaxed);
        }
        self.push(Item {
            frame: out,
            deliver_at_ns,
        })?;
        if duplicate {
            // A full queue here just loses the duplicate.
            let _ = self.push(Item {
                frame: out,
                deliver_at_ns,
            });
        }
        self.peer.wake();
        Ok(())
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<CanFrame>, CanError> {
        let deadline = now_ns().saturating_add(timeout.as_nanos().min(u128::from(u64::MAX)) as u64);
        loop {
            if self.shared.bus_off.load(Ordering::Relaxed) {
                return Err(CanError::BusOff);
            }
            let pending = &self.in_faults.pending_error_frames;
            if pending
                .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| n.checked_sub(1))
                .is_ok()
            {
                return Err(CanError::ErrorFrame {
                    class: CAN_ERR_BUSERROR,
                });
            }
            let now = now_ns();
            let mut wait_until = deadline;
            if let Ok(head) = self.rx.peek() {
                if head.deliver_at_ns <= now {
                    let item = self.rx.pop().map_err(|_| CanError::Unsupported)?;
                    return Ok(Some(item.frame));
                }
                wait_until = wait_until.min(head.deliver_at_ns);
            }
            if now >= deadline {
                return Ok(None);
            }
            std::thread::park_timeout(Duration::from_nanos(wait_until.saturating_sub(now)));
        }
    }

    fn state(&self) -> BusState {
        if self.shared.bus_off.load(Ordering::Relaxed) {
            BusState::BusOff
        } else {
            BusState::Active
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_cross_in_order() {
        let (mut a, mut b, _) = mock_pair(16, 1);
        for i in 0..5u8 {
            a.send(&CanFrame::new(1, &[i])).unwrap();
        }
        for i in 0..5u8 {
            let f = b.recv_timeout(Duration::ZERO).unwrap().unwrap();
            assert_eq!(f.payload(), &[i]);
        }
        assert!(
            b.recv_timeout(Duration::from_micros(100))
                .unwrap()
                .is_none()
        );
    }

    #[test]
    fn receiver_wakes_on_send_from_other_thread() {
        let (mut a, mut b, _) = mock_pair(16, 1);
        b.bind_current_thread();
        let h = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(5));
            a.send(&CanFrame::new(3, &[7])).unwrap();
            a
        });
        let t0 = now_ns();
        let f = b.recv_timeout(Duration::from_secs(2)).unwrap().unwrap();
        assert_eq!(f.id, 3);
        assert!(now_ns() - t0 < 1_000_000_000);
        h.join().unwrap();
    }

    #[test]
    fn faults_drop_duplicate_corrupt_delay_and_bus_off() {
        let (mut a, mut b, c) = mock_pair(64, 7);
        c.a_to_b.silent.store(true, Ordering::Relaxed);
        a.send(&CanFrame::new(1, &[1])).unwrap();
        assert!(b.recv_timeout(Duration::ZERO).unwrap().is_none());
        c.a_to_b.silent.store(false, Ordering::Relaxed);

        Faults::set(&c.a_to_b.duplicate_ppm, 1.0);
        a.send(&CanFrame::new(1, &[2])).unwrap();
        assert!(b.recv_timeout(Duration::ZERO).unwrap().is_some());
        assert!(b.recv_timeout(Duration::ZERO).unwrap().is_some());
        Faults::set(&c.a_to_b.duplicate_ppm, 0.0);

        Faults::set(&c.a_to_b.corrupt_ppm, 1.0);
        a.send(&CanFrame::new(1, &[0, 0, 0, 0])).unwrap();
        let f = b.recv_timeout(Duration::ZERO).unwrap().unwrap();
        assert_eq!(f.payload().iter().map(|x| x.count_ones()).sum::<u32>(), 1);
        // Only the bits asked for: bit 7 of byte 2.
        c.a_to_b.corrupt_bits.store(1 << 23, Ordering::Relaxed);
        for _ in 0..20 {
            a.send(&CanFrame::new(1, &[0, 0, 0, 0])).unwrap();
            let f = b.recv_timeout(Duration::ZERO).unwrap().unwrap();
            assert_eq!(f.payload(), &[0, 0, 0x80, 0]);
        }
        // A mask outside a short frame flips nothing.
        c.a_to_b.corrupt_bits.store(1 << 63, Ordering::Relaxed);
        a.send(&CanFrame::new(1, &[0, 0])).unwrap();
        assert_eq!(
            b.recv_timeout(Duration::ZERO).unwrap().unwrap().payload(),
            &[0, 0]
        );
        c.a_to_b.corrupt_bits.store(0, Ordering::Relaxed);
        assert_eq!(c.a_to_b.corrupted.load(Ordering::Relaxed), 21);
        Faults::set(&c.a_to_b.corrupt_ppm, 0.0);

        Faults::set(&c.a_to_b.delay_ppm, 1.0);
        c.a_to_b.delay_us.store(3000, Ordering::Relaxed);
        a.send(&CanFrame::new(1, &[5])).unwrap();
        assert!(b.recv_timeout(Duration::ZERO).unwrap().is_none());
        assert!(b.recv_timeout(Duration::from_millis(50)).unwrap().is_some());
        assert_eq!(c.a_to_b.delayed.load(Ordering::Relaxed), 1);
        Faults::set(&c.a_to_b.delay_ppm, 0.0);

        c.a_to_b.inject_error_frames(1);
        assert!(matches!(
            b.recv_timeout(Duration::ZERO),
            Err(CanError::ErrorFrame { .. })
        ));

        c.shared.bus_off.store(true, Ordering::Relaxed);
        assert!(matches!(
            a.send(&CanFrame::new(1, &[1])),
            Err(CanError::BusOff)
        ));
        assert!(matches!(
            b.recv_timeout(Duration::ZERO),
            Err(CanError::BusOff)
        ));
        assert_eq!(b.state(), BusState::BusOff);
    }
}
