//! Feature specifications (from the file's metadata) and the fixed-capacity ring buffers the
//! feature builders read.
//!
//! Before a history is full, samples older than the first one are taken to equal the first
//! sample (the ring is pre-filled with it): the same rule as `grf_train.weights.stage1_features`.

use crate::error::LoadError;
use leg_model::JointState;
use serde::Deserialize;

/// Longest history a builder may hold, in ticks (about 17 minutes at 1 kHz).
pub const MAX_HISTORY: usize = 1 << 20;

/// A joint-state component a feature can read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    /// Hip angle, rad.
    Q1,
    /// Knee angle, rad.
    Q2,
    /// Hip velocity, rad/s.
    Dq1,
    /// Knee velocity, rad/s.
    Dq2,
    /// Hip torque, N m.
    Tau1,
    /// Knee torque, N m.
    Tau2,
}

impl Signal {
    /// Parse a metadata name (`q1`, `q2`, `dq1`, `dq2`, `tau1`, `tau2`).
    pub fn parse(name: &str) -> Option<Signal> {
        match name {
            "q1" => Some(Signal::Q1),
            "q2" => Some(Signal::Q2),
            "dq1" => Some(Signal::Dq1),
            "dq2" => Some(Signal::Dq2),
            "tau1" => Some(Signal::Tau1),
            "tau2" => Some(Signal::Tau2),
            _ => None,
        }
    }

    /// Index of this component in [`Signal::components`] order (q1, q2, dq1, dq2, tau1, tau2).
    #[inline(always)]
    pub fn index(self) -> usize {
        self as usize
    }

    /// Joint-state components per sample (q1, q2, dq1, dq2, tau1, tau2).
    pub const COUNT: usize = 6;

    /// All six components of `s` in f32 (the precision the networks see), in index order.
    #[inline(always)]
    pub fn components(s: &JointState) -> [f32; Signal::COUNT] {
        [
            s.q[0] as f32,
            s.q[1] as f32,
            s.dq[0] as f32,
            s.dq[1] as f32,
            s.tau[0] as f32,
            s.tau[1] as f32,
        ]
    }

    /// The value of this component in `s`.
    #[inline(always)]
    pub fn get(self, s: &JointState) -> f64 {
        match self {
            Signal::Q1 => s.q[0],
            Signal::Q2 => s.q[1],
            Signal::Dq1 => s.dq[0],
            Signal::Dq2 => s.dq[1],
            Signal::Tau1 => s.tau[0],
            Signal::Tau2 => s.tau[1],
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Stage1Json {
    signals: Vec<String>,
    lags_ms: Vec<u64>,
    #[serde(default)]
    torques: Vec<String>,
    #[serde(default = "one")]
    period_ms: u64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BridgeJson {
    count: u64,
    interval_ms: u64,
    #[serde(default = "one")]
    period_ms: u64,
}

fn one() -> u64 {
    1
}

/// Stage-1 input specification: each signal at each lag (signal-major), then torques at t.
#[derive(Debug, Clone, PartialEq)]
pub struct Stage1Features {
    /// `(signal, lag in ticks)` per input column, in column order.
    pub columns: Vec<(Signal, usize)>,
    /// Tick period, ms (the estimator is updated once per period).
    pub period_ms: u64,
    /// Largest lag, ticks.
    pub max_lag: usize,
}

impl Stage1Features {
    /// The authors' specification: q1, q2, dq1, dq2 at 0, 20, 40 ms; tau1, tau2 at 0; 1 ms ticks.
    pub fn authors() -> Stage1Features {
        let mut columns = Vec::new();
        for s in [Signal::Q1, Signal::Q2, Signal::Dq1, Signal::Dq2] {
            for lag in [0, 20, 40] {
                columns.push((s, lag));
            }
        }
        columns.push((Signal::Tau1, 0));
        columns.push((Signal::Tau2, 0));
        Stage1Features {
            columns,
            period_ms: 1,
            max_lag: 40,
        }
    }

    /// Parse the `stage1.features` JSON.
    pub fn parse(json: &str) -> Result<Stage1Features, LoadError> {
        let err = |reason: String| LoadError::Features {
            stage: "stage1".into(),
            reason,
        };
        let j: Stage1Json =
            serde_json::from_str(json).map_err(|e| err(format!("bad JSON: {e}")))?;
        if j.period_ms == 0 {
            return Err(err("period_ms must be >= 1".into()));
        }
        let mut columns = Vec::new();
        let mut max_lag = 0;
        for name in &j.signals {
            let s = Signal::parse(name).ok_or_else(|| {
                err(format!(
                    "unknown signal {name:?} (expected q1, q2, dq1, dq2, tau1, tau2)"
                ))
            })?;
            for &lag in &j.lags_ms {
                if !lag.is_multiple_of(j.period_ms) {
                    return Err(err(format!(
                        "lag {lag} ms is not a multiple of period_ms {}",
                        j.period_ms
                    )));
                }
                let ticks = lag / j.period_ms;
                if ticks as u128 >= MAX_HISTORY as u128 {
                    return Err(err(format!(
                        "lag {lag} ms exceeds the history capacity {MAX_HISTORY} ticks"
                    )));
                }
                let ticks = ticks as usize;
                max_lag = max_lag.max(ticks);
                columns.push((s, ticks));
            }
        }
        for name in &j.torques {
            let s = Signal::parse(name)
                .ok_or_else(|| err(format!("unknown torque {name:?} (expected tau1, tau2)")))?;
            columns.push((s, 0));
        }
        if columns.is_empty() {
            return Err(err("selects no input columns".into()));
        }
        Ok(Stage1Features {
            columns,
            period_ms: j.period_ms,
            max_lag,
        })
    }

    /// The JSON form (as written by `grf_train.weights`), for reports. Lags are listed per column.
    pub fn describe(&self) -> String {
        let cols: Vec<String> = self
            .columns
            .iter()
            .map(|(s, lag)| format!("{s:?}@{}ms", *lag as u64 * self.period_ms))
            .collect();
        cols.join(",")
    }
}

/// Bridge input specification: the last `count` stage-1 outputs spaced `step` ticks, oldest first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BridgeFeatures {
    /// Number of stage-1 outputs.
    pub count: usize,
    /// Spacing, ticks.
    pub step: usize,
    /// Tick period, ms.
    pub period_ms: u64,
}

impl BridgeFeatures {
    /// The paper's specification: 20 outputs at 20 ms spacing, 1 ms ticks.
    pub fn paper() -> BridgeFeatures {
        BridgeFeatures {
            count: 20,
            step: 20,
            period_ms: 1,
        }
    }

    /// Parse the `bridge.features` JSON.
    pub fn parse(json: &str) -> Result<BridgeFeatures, LoadError> {
        let err = |reason: String| LoadError::Features {
            stage: "bridge".into(),
            reason,
        };
        let j: BridgeJson =
            serde_json::from_str(json).map_err(|e| err(format!("bad JSON: {e}")))?;
        if j.period_ms == 0 {
            return Err(err("period_ms must be >= 1".into()));
        }
        if j.count == 0 {
            return Err(err("count must be >= 1".into()));
        }
        if j.interval_ms == 0 || !j.interval_ms.is_multiple_of(j.period_ms) {
            return Err(err(format!(
                "interval_ms {} must be a positive multiple of period_ms {}",
                j.interval_ms, j.period_ms
            )));
        }
        let step = j.interval_ms / j.period_ms;
        let span = (j.count as u128 - 1) * step as u128 + 1;
        if span > MAX_HISTORY as u128 {
            return Err(err(format!(
                "history of {span} ticks exceeds the capacity {MAX_HISTORY}"
            )));
        }
        Ok(BridgeFeatures {
            count: j.count as usize,
            step: step as usize,
            period_ms: j.period_ms,
        })
    }

    /// Ticks spanned by the window minus one: `(count - 1) * step`.
    pub fn span(&self) -> usize {
        (self.count - 1) * self.step
    }
}

/// The bridge's input window: every `step`-th of the most recent `(count - 1) step + 1` values,
/// oldest first, kept as `step` interleaved rings of `count` values (ring `p` receives the
/// values pushed at ticks `p` modulo `step`), so that each tick's window is one contiguous slice
/// of the ring that just received a value (one copy into the network's input, a few cache
/// lines). Never allocates after `new`.
#[derive(Debug, Clone)]
pub struct Window {
    rings: Vec<Ring<f32>>,
    /// The ring that received the newest value.
    phase: usize,
    count: usize,
}

impl Window {
    /// A window of `count` values spaced `step` ticks (both at least 1), filled with zeros.
    pub fn new(count: usize, step: usize) -> Window {
        let count = count.max(1);
        Window {
            rings: (0..step.max(1)).map(|_| Ring::new(count, 0.0)).collect(),
            phase: 0,
            count,
        }
    }

    /// Every value of every ring set to `v` (as if `v` had been pushed for the whole span).
    pub fn fill(&mut self, v: f32) {
        for r in &mut self.rings {
            r.fill(v);
        }
    }

    /// Push the newest value (one tick later than the previous one).
    #[inline(always)]
    pub fn push(&mut self, v: f32) {
        self.phase += 1;
        if self.phase == self.rings.len() {
            self.phase = 0;
        }
        self.rings[self.phase].push(v);
    }

    /// The window, oldest first: the values pushed `(count - 1) step`, ..., `step`, 0 ticks ago.
    #[inline(always)]
    pub fn values(&self) -> &[f32] {
        self.rings[self.phase].recent(self.count)
    }
}

/// A fixed-capacity ring buffer of the most recent samples; never allocates after `new`.
///
/// Stored mirrored (every sample written at `i` and `i + capacity`), so reading `k` samples
/// back is one branch-free index: `head + capacity - k`.
#[derive(Debug, Clone)]
pub struct Ring<T: Copy> {
    buf: Vec<T>,
    cap: usize,
    head: usize,
}

impl<T: Copy> Ring<T> {
    /// A ring holding `capacity >= 1` samples, all set to `fill`.
    pub fn new(capacity: usize, fill: T) -> Ring<T> {
        let cap = capacity.max(1);
        Ring {
            buf: vec![fill; 2 * cap],
            cap,
            head: 0,
        }
    }

    /// Capacity in samples.
    pub fn capacity(&self) -> usize {
        self.cap
    }

    /// Set every slot to `v` (seeding the history with one sample).
    pub fn fill(&mut self, v: T) {
        self.buf.fill(v);
    }

    /// Append the newest sample, dropping the oldest.
    #[inline(always)]
    pub fn push(&mut self, v: T) {
        self.head += 1;
        if self.head == self.cap {
            self.head = 0;
        }
        self.buf[self.head] = v;
        self.buf[self.head + self.cap] = v;
    }

    /// The sample `k` pushes ago (0 = newest); `k` beyond the capacity reads the oldest.
    #[inline(always)]
    pub fn ago(&self, k: usize) -> T {
        let k = k.min(self.cap - 1);
        self.buf[self.head + self.cap - k]
    }

    /// The `n` most recent samples, oldest first, as one contiguous slice (the mirrored storage
    /// makes every window contiguous); `n` is capped at the capacity.
    #[inline(always)]
    pub fn recent(&self, n: usize) -> &[T] {
        let n = n.min(self.cap);
        let newest = self.head + self.cap;
        &self.buf[newest + 1 - n..=newest]
    }
}

impl<const N: usize> Ring<[f32; N]> {
    /// The stored rows as one flat slice, and the flat index just past the newest row: value
    /// `c` of the row `k` ticks back (`k < capacity`) is at `end - (k + 1) N + c`.
    #[inline(always)]
    pub fn flat(&self) -> (&[f32], usize) {
        (self.buf.as_flattened(), (self.head + self.cap + 1) * N)
    }
}

#[cfg(test)]
mod tests {
    use super::Ring;

    #[test]
    fn flat_rows_read_as_ago() {
        let mut r = Ring::new(4, [0.0f32; 3]);
        r.fill([-1.0; 3]);
        for i in 0..11 {
            r.push([i as f32, i as f32 + 0.25, i as f32 + 0.5]);
            let (flat, end) = r.flat();
            for k in 0..4 {
                for c in 0..3 {
                    assert_eq!(
                        flat[end - 3 * (k + 1) + c],
                        r.ago(k)[c],
                        "tick {i} k {k} c {c}"
                    );
                }
            }
        }
    }

    #[test]
    fn window_is_the_strided_history_of_a_plain_ring() {
        for (count, step) in [(20, 20), (40, 5), (3, 1), (1, 7), (5, 3)] {
            let span = (count - 1) * step;
            let mut plain = Ring::new(span + 1, 0.0f32);
            let mut w = super::Window::new(count, step);
            plain.fill(-1.0);
            w.fill(-1.0);
            for i in 0..(3 * span + 11) {
                let v = i as f32 * 0.5 + 1.0;
                plain.push(v);
                w.push(v);
                let want: Vec<f32> = plain
                    .recent(span + 1)
                    .iter()
                    .step_by(step)
                    .copied()
                    .collect();
                assert_eq!(w.values(), &want[..], "count {count} step {step} tick {i}");
            }
        }
    }

    #[test]
    fn ring_reads_back_in_order() {
        let mut r = Ring::new(5, 0i32);
        r.fill(-1);
        for i in 0..23 {
            r.push(i);
            for k in 0..7 {
                let want = if k <= 4 {
                    (i - k as i32).max(-1)
                } else {
                    (i - 4).max(-1)
                };
                assert_eq!(r.ago(k), want, "i {i} k {k}");
            }
        }
        assert_eq!(r.capacity(), 5);
        assert_eq!(r.recent(3), &[20, 21, 22]);
        assert_eq!(r.recent(9), &[18, 19, 20, 21, 22], "capped at the capacity");
        assert_eq!(r.recent(0), &[] as &[i32]);
    }
}
