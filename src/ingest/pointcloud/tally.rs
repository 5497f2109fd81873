//! What the decoders count of each scan while its points go to the archive.

/// Per-scan tallies kept while decoding.
#[derive(Debug, Clone, Default)]
pub struct ScanTally {
    pub valid: u64,
    pub direction_only: u64,
    pub invalid: u64,
    pub min: [f64; 3],
    pub max: [f64; 3],
    pub intensity_min: Option<f64>,
    pub intensity_max: Option<f64>,
}

impl ScanTally {
    pub fn new() -> Self {
        ScanTally {
            min: [f64::INFINITY; 3],
            max: [f64::NEG_INFINITY; 3],
            ..Default::default()
        }
    }

    #[inline]
    pub fn add(&mut self, p: [f64; 3], intensity: Option<f32>) {
        self.valid += 1;
        for i in 0..3 {
            self.min[i] = self.min[i].min(p[i]);
            self.max[i] = self.max[i].max(p[i]);
        }
        if let Some(v) = intensity {
            let v = v as f64;
            self.intensity_min = Some(self.intensity_min.map_or(v, |m| m.min(v)));
            self.intensity_max = Some(self.intensity_max.map_or(v, |m| m.max(v)));
        }
    }

    /// World bounds, or none without points.
    pub fn bounds(&self) -> Option<([f64; 3], [f64; 3])> {
        (self.valid > 0).then_some((self.min, self.max))
    }
}
