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

    /// Reads every recorded scalar into `metrics`.
    pub fn write_into(self, metrics: &mut Metrics) {
        if self.entries.is_empty() {
            return;
        }
        let values: Vec<&Tensor> = self.entries.iter().map(|(_, t)| t).collect();
        let values = Tensor::stack(&values, 0).to_device(Device::Cpu);
        let values = Vec::<f32>::try_from(values).expect("scalars are f32");
        for ((name, _), value) in self.entries.into_iter().zip(values) {
            metrics.insert(name, value as f64);
        }
    }
}
