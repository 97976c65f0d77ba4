//! Training metrics: named scalars, gathered as tensors during an update and read from the
//! device once at its end (one synchronisation instead of one per metric).

use std::collections::BTreeMap;

use tch::{Device, Kind, Tensor};

/// Metric name -> value of one update (e.g. `image_loss`, `actor_loss`).
pub type Metrics = BTreeMap<String, f64>;

#[derive(Default)]
pub struct ScalarLog {
    entries: Vec<(String, Tensor)>,
}

impl ScalarLog {
    /// Records the mean of `value` (detached) under `name`.
    pub fn mean(&mut self, name: &str, value: &Tensor) {
        self.entries.push((
            name.to_string(),
            value.detach().to_kind(Kind::Float).mean(Kind::Float),
        ));
    }

    /// Records the mean of `value` under `name` and its standard deviation (over every
    /// element) under `name_std`.
    pub fn mean_std(&mut self, name: &str, value: &Tensor) {
        self.mean(name, value);
        let value = value.detach().to_kind(Kind::Float);
        self.entries.push((format!("{name}_std"), value.std(false)));
    }

    /// Takes over every scalar of `other`.
    pub fn append(&mut self, other: ScalarLog) {
        self.entries.extend(other.entries);
    }

    /// The recorded names, and their values stacked into one float tensor on the device.
    fn stacked(self) -> Option<(Vec<String>, Tensor)> {
        if self.entries.is_empty() {
            return None;
        }
        let values: Vec<&Tensor> = self.entries.iter().map(|(_, t)| t).collect();
        let values = Tensor::stack(&values, 0);
        Some((self.entries.into_iter().map(|(n, _)| n).collect(), values))
    }

    /// Reads every recorded scalar into `metrics`.
    pub fn write_into(self, metrics: &mut Metrics) {
        let Some((names, values)) = self.stacked() else {
            return;
        };
        let values = Vec::<f32>::try_from(values.to_device(Device::Cpu)).expect("scalars are f32");
        for (name, value) in names.into_iter().zip(values) {
            metrics.insert(name, value as f64);
        }
    }
}

/// The end of a timed phase of an update: on a GPU, waits for the device when `sync` (so the
/// phase's host time is its device time); otherwise returns at once, reading nothing back.
pub fn phase_done(device: Device, sync: bool) {
    if let Device::Cuda(index) = device {
        if sync {
            tch::Cuda::synchronize(index as i64);
        }
    }
}

/// Every update's scalars summed on the device, read once every `every` updates: the
/// agent's `metrics_every`. An update that closes no window reads nothing back, so on a GPU
/// the host can run ahead by a whole window; the window's read returns each scalar's mean
/// over the updates that recorded it.
pub struct MetricWindow {
    every: u64,
    /// The running sum on the device of updates that recorded the same names, with its count.
    pending: Option<(Vec<String>, Tensor, u64)>,
    /// Sums read back early (the recorded names changed mid-window), with their counts.
    read: BTreeMap<String, (f64, u64)>,
}

impl MetricWindow {
    pub fn new(every: u64) -> MetricWindow {
        MetricWindow {
            every: every.max(1),
            pending: None,
            read: BTreeMap::new(),
        }
    }

    /// Adds one update's scalars. `step` is the agent's step after that update: when it is
    /// a multiple of `every`, the window is read and its means written into `metrics`.
    pub fn add(&mut self, log: ScalarLog, step: u64, metrics: &mut Metrics) {
        if let Some((names, values)) = log.stacked() {
            let values = values.detach();
            match self.pending.as_mut() {
                Some((pending, sum, count)) if *pending == names => {
                    *sum += values;
                    *count += 1;
                }
                _ => {
                    self.flush();
                    self.pending = Some((names, values, 1));
                }
            }
        }
        if step % self.every == 0 {
            self.close(metrics);
        }
    }

    /// Reads the window now, whatever the step, and writes the means of what it holds into
    /// `metrics` (nothing when no update was added since the last read).
    pub fn close(&mut self, metrics: &mut Metrics) {
        self.flush();
        for (name, (sum, count)) in std::mem::take(&mut self.read) {
            metrics.insert(name, sum / count as f64);
        }
    }

    /// [`close`](Self::close) into a fresh `Metrics` (`Agent::close_metric_window`).
    pub fn take(&mut self) -> Metrics {
        let mut metrics = Metrics::new();
        self.close(&mut metrics);
        metrics
    }

    /// Reads the pending sums from the device into `read`.
    fn flush(&mut self) {
        let Some((names, sum, count)) = self.pending.take() else {
            return;
        };
        let values = Vec::<f32>::try_from(sum.to_device(Device::Cpu)).expect("scalars are f32");
        for (name, value) in names.into_iter().zip(values) {
            let slot = self.read.entry(name).or_insert((0.0, 0));
            slot.0 += value as f64;
            slot.1 += count;
        }
    }
}
