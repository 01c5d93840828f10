//! Streaming decimation of a signal to a screen's resolution: a min/max envelope per column.
//!
//! [`Envelope`] takes samples `(x, y)` in order of non-decreasing `x` (distance or time, as
//! the plant records them) without knowing the final range: it keeps at most
//! [`Envelope::capacity`] buckets of equal width starting at `x = 0`; when a sample falls past
//! the last bucket, neighbouring buckets are merged pairwise and the width doubles. Each bucket
//! keeps its first, last, smallest and largest value, so merging is exact and no peak is lost
//! however long the signal: memory is fixed, independent of the recording's length.
//! [`Envelope::columns`] re-bins the buckets into the plot's pixel columns for drawing.

/// One bucket (or pixel column) of the envelope.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Column {
    /// First value in the bucket.
    pub first: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
    /// Last value.
    pub last: f64,
    /// Smallest x in the bucket.
    pub x_min: f64,
    /// Largest x in the bucket.
    pub x_max: f64,
}

impl Column {
    fn new(x: f64, y: f64) -> Self {
        Column {
            first: y,
            min: y,
            max: y,
            last: y,
            x_min: x,
            x_max: x,
        }
    }

    fn add(&mut self, x: f64, y: f64) {
        self.min = self.min.min(y);
        self.max = self.max.max(y);
        self.last = y;
        self.x_min = self.x_min.min(x);
        self.x_max = self.x_max.max(x);
    }

    /// `self` followed by `later`.
    fn merge(&mut self, later: &Column) {
        self.min = self.min.min(later.min);
        self.max = self.max.max(later.max);
        self.last = later.last;
        self.x_min = self.x_min.min(later.x_min);
        self.x_max = self.x_max.max(later.x_max);
    }
}

/// A min/max envelope of bounded size (see the module docs).
#[derive(Debug, Clone)]
pub struct Envelope {
    width: f64,
    buckets: Vec<Option<Column>>,
    capacity: usize,
    samples: u64,
    y_min: f64,
    y_max: f64,
}

impl Envelope {
    /// An envelope of at most `capacity` buckets (at least 2), the first `initial_width` wide.
    pub fn new(capacity: usize, initial_width: f64) -> Self {
        let width = if initial_width.is_finite() && initial_width > 0.0 {
            initial_width
        } else {
            1e-3
        };
        Envelope {
            width,
            buckets: Vec::new(),
            capacity: capacity.max(2),
            samples: 0,
            y_min: f64::INFINITY,
            y_max: f64::NEG_INFINITY,
        }
    }

    /// The largest number of buckets kept.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Adds a sample; non-finite `x` or `y` are skipped (a gap in the data, not a value).
    /// Negative `x` count as 0.
    pub fn push(&mut self, x: f64, y: f64) {
        if !x.is_finite() || !y.is_finite() {
            return;
        }
        let x = x.max(0.0);
        let mut i = (x / self.width) as usize;
        while i >= self.capacity {
            self.halve();
            i = (x / self.width) as usize;
        }
        if self.buckets.len() <= i {
            self.buckets.resize(i + 1, None);
        }
        match &mut self.buckets[i] {
            Some(c) => c.add(x, y),
            slot @ None => *slot = Some(Column::new(x, y)),
        }
        self.samples += 1;
        self.y_min = self.y_min.min(y);
        self.y_max = self.y_max.max(y);
    }

    fn halve(&mut self) {
        let merged: Vec<Option<Column>> = self
            .buckets
            .chunks(2)
            .map(|pair| {
                let mut out: Option<Column> = None;
                for c in pair.iter().flatten() {
                    match &mut out {
                        Some(o) => o.merge(c),
                        None => out = Some(*c),
                    }
                }
                out
            })
            .collect();
        self.buckets = merged;
        self.width *= 2.0;
    }

    /// Samples taken.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// Smallest and largest value taken (`None` before the first).
    pub fn y_range(&self) -> Option<(f64, f64)> {
        (self.samples > 0).then_some((self.y_min, self.y_max))
    }

    /// Largest x taken (`None` before the first).
    pub fn x_end(&self) -> Option<f64> {
        self.buckets.iter().rev().flatten().next().map(|c| c.x_max)
    }

    /// The envelope re-binned into `n` columns over `[0, x_span)`: column `k` holds the buckets
    /// whose first x falls in `[k, k + 1) x_span / n`. Empty columns are `None` (a gap).
    pub fn columns(&self, n: usize, x_span: f64) -> Vec<Option<Column>> {
        let n = n.max(1);
        let mut out: Vec<Option<Column>> = vec![None; n];
        if x_span.is_nan() || x_span <= 0.0 {
            return out;
        }
        for c in self.buckets.iter().flatten() {
            let k = ((c.x_min / x_span) * n as f64) as usize;
            let k = k.min(n - 1);
            match &mut out[k] {
                Some(o) => o.merge(c),
                None => out[k] = Some(*c),
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_single_peak_survives_any_length() {
        let mut e = Envelope::new(100, 1e-3);
        for i in 0..1_000_000u32 {
            let x = f64::from(i) * 0.01;
            let y = if i == 654_321 { 7.0 } else { (x * 0.1).sin() };
            e.push(x, y);
        }
        assert!(e.buckets.len() <= 100);
        let cols = e.columns(50, e.x_end().unwrap_or(0.0) * 1.0001);
        let max = cols
            .iter()
            .flatten()
            .map(|c| c.max)
            .fold(f64::NEG_INFINITY, f64::max);
        assert_eq!(max, 7.0);
        let min = cols
            .iter()
            .flatten()
            .map(|c| c.min)
            .fold(f64::INFINITY, f64::min);
        assert!((min + 1.0).abs() < 1e-6, "{min}");
        assert_eq!(e.samples(), 1_000_000);
    }

    #[test]
    fn first_and_last_keep_their_order_and_gaps_stay_empty() {
        let mut e = Envelope::new(10, 1.0);
        e.push(0.5, 1.0);
        e.push(0.6, 3.0);
        e.push(0.7, 2.0);
        e.push(5.5, f64::NAN);
        e.push(8.2, -1.0);
        let cols = e.columns(10, 10.0);
        let c0 = cols[0].unwrap();
        assert_eq!((c0.first, c0.min, c0.max, c0.last), (1.0, 1.0, 3.0, 2.0));
        assert!(cols[5].is_none());
        assert_eq!(cols[8].unwrap().first, -1.0);
        assert_eq!(e.samples(), 4);
    }
}
