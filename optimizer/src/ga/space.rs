//! The search space: which parameters a filter has, their bounds and scales, and the map
//! from genes in `[0, 1]` to typed [`FilterParams`].
//!
//! # Default bounds (per segment unless stated; all log₁₀-scaled except ζ and κ)
//!
//! | parameter | bounds | why |
//! |---|---|---|
//! | σ²g (deg²/s), Local and Matricial | 1e-7 … 1e4 | MEMS angle random walk is 1e-4…3e-3 deg²/s; tuned values go well below it when the gyro is trusted between updates, and far above it when σ²g absorbs scale and model errors during gait |
//! | σ²g (deg²/s), Markovian (`markovian_sigma2_g`) | 1e-7 … 1e6 | the same, plus room to drop a segment's gyro: the joint rows can carry a segment from its neighbour, and on the bundled trial the shank and foot often prefer that. At 1e4 the upper bound decided 5–13 values per Markovian study (seeds 1–5, cold); above ≈1e5 the prediction variance of one step dwarfs every measurement variance and the cost no longer changes, so 1e6 reaches the plateau. Validation RMSE did not improve with it (docs/results.md, Bounds): the narrower range was a hidden regulariser, which a bound should not be. Widening the Local and Matricial range the same way made their GA runs worse (mean training RMSE 1.69 → 1.72°), so they keep 1e4 |
//! | σ²bg (deg²/s³) | 1e-10 … 1e1 | from a bias that is constant over a window (in-run drift of MEMS gyros is 1e-6…1e-3) up to fast bias changes from temperature and velocity-dependent errors |
//! | τg (s) | 0.02 … 1e4 | from a bias state that is white noise at 50 Hz (τg = T makes a = 1 − T/τg zero; below T the Euler discretisation F = I + A·T would flip its sign, so a study refuses a lower bound under the trial's sample period) to a bias constant over the trial |
//! | σ²a (deg²) | 1e-3 … 1e4 | accelerometer-angle noise of a static MEMS sensor (≈0.1°) up to the tens of degrees motion adds during swing; a huge σ²a with a permissive ζ turns the update into a slow average of the accelerometer angle, which tuning often prefers |
//! | ζ (m/s²), linear | 0.01 … 20 | ρ = \|‖a‖ − g\| is a few hundredths of m/s² at rest (noise), several m/s² in swing and up to ≈2 g at heel strike; 20 m/s² admits every sample, so ungated filters (often preferred with a large σ²a) are inside the range. The linear scale the SPEC asks for spends most genes on permissive values |
//! | σ²e (deg², per joint) | 1e-5 … 1e2 | potentiometers with 0.25 % linearity (≈0.3–0.8° over their range) plus mechanical play. Tuning sometimes drives σ²e to the lower bound (the joint row as a hard constraint); lowering the bound to 1e-7 moved those values onto the new bound (0–3 per Markovian study), so this is a direction without an interior optimum, not a bound set too tight, and the flag stays |
//! | p_θ (deg², when tuned) | 1e-3 … 1e3 | from trusting the initial accelerometer angle to ignoring it |
//! | κ (complementary, log) | 1e-4 … 1 | from barely nudging the gyro estimate to replacing it with the accelerometer angle |
//! | ρ₀ (soft, m/s², log) | 1e-3 … 1e2 | from a variance that grows a millionfold at ρ = 1 m/s² (a hard gate) to no ρ term (ρ is below 20 m/s² in gait) |
//! | ω₀ (soft, deg/s, log) | 1e-1 … 1e4 | from a rate term that dominates at any motion to none (gait rates are below 600 deg/s) |
//! | τ_lp (lp-local, s, log) | 0.1 … 30 | from a low-pass that follows one step of gait to one that averages over a dozen strides (VQF's default is 3 s); a τ_lp below the sample period acts as one period, keeping the cut-off under the Nyquist frequency |
//! | σ²_lp (lp-local, deg², log) | 1e-4 … 1e4 | from a low-passed row trusted as a constraint to one that barely moves the estimate |
//! | kᵢ (complementary-pi, s⁻², log) | 1e-6 … 1e2 | from a bias integrator that learns over hours to one that follows the bias within a second; the upper bound keeps the PI loop stable at any rate of 10 Hz or more (kᵢT² ≤ 1, see `filters/complementary_pi.rs`) |
//!
//! Tuned values within 1 % (in gene space) of a bound are checked by moving the bound out
//! (a decade, or a tenth of a linear range): if the training cost drops by more than 0.1 %
//! the bound decided the value and it is flagged; otherwise the cost does not depend on the
//! parameter there (a ζ above every ρ, a variance too small to matter) and it is listed as
//! insensitive.

use serde::{Deserialize, Serialize};

use crate::filters::{
    ComplementaryPiSegment, ComplementarySegment, FilterKind, FilterParams, GatedSegmentModel, LpSegmentModel,
    SegmentModel, SoftSegmentModel,
};

/// How a gene maps onto a parameter between its bounds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "lowercase")]
pub enum Scale {
    /// value = lo · (hi/lo)^gene
    Log,
    /// value = lo + (hi − lo) · gene
    Linear,
}

/// One tunable parameter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ParameterDef {
    /// e.g. `trunk.sigma2_g`, `knee.sigma2_e`, `zeta`.
    pub name: String,
    pub lo: f64,
    pub hi: f64,
    pub scale: Scale,
}

impl ParameterDef {
    pub fn decode(&self, gene: f64) -> f64 {
        let g = gene.clamp(0.0, 1.0);
        match self.scale {
            Scale::Log => self.lo * (self.hi / self.lo).powf(g),
            Scale::Linear => self.lo + (self.hi - self.lo) * g,
        }
    }

    pub fn encode(&self, value: f64) -> f64 {
        let g = match self.scale {
            Scale::Log => (value / self.lo).ln() / (self.hi / self.lo).ln(),
            Scale::Linear => (value - self.lo) / (self.hi - self.lo),
        };
        g.clamp(0.0, 1.0)
    }
}

/// An ordered list of parameters: the coordinates of a gene vector.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ParameterSpace {
    pub parameters: Vec<ParameterDef>,
}

impl ParameterSpace {
    pub fn dimension(&self) -> usize {
        self.parameters.len()
    }

    pub fn decode(&self, genes: &[f64]) -> Vec<f64> {
        self.parameters.iter().zip(genes).map(|(p, g)| p.decode(*g)).collect()
    }

    /// The parameters whose gene lies within `margin` of 0 or 1: (index, true for the
    /// upper bound).
    pub fn near_bounds(&self, genes: &[f64], margin: f64) -> Vec<(usize, bool)> {
        genes
            .iter()
            .enumerate()
            .filter(|(_, g)| **g <= margin || **g >= 1.0 - margin)
            .map(|(i, g)| (i, *g >= 1.0 - margin))
            .collect()
    }

    /// The value a decade (log scale) or a tenth of the range (linear scale) beyond the bound,
    /// to test whether the bound is binding; `None` where the bound is a hard limit (κ ≤ 1, a
    /// positive ζ).
    pub fn beyond_bound(&self, index: usize, upper: bool) -> Option<f64> {
        let p = &self.parameters[index];
        let name = p.name.rsplit('.').next().unwrap_or(&p.name);
        match (p.scale, upper) {
            (_, true) if name == "kappa" && p.hi >= 1.0 => None,
            (Scale::Log, true) => Some(p.hi * 10.0),
            (Scale::Log, false) => Some(p.lo / 10.0),
            (Scale::Linear, true) => Some(p.hi + 0.1 * (p.hi - p.lo)),
            (Scale::Linear, false) => {
                let v = p.lo - 0.1 * (p.hi - p.lo);
                (v > 0.0).then_some(v).or(Some(p.lo / 10.0)).filter(|v| *v > 0.0)
            }
        }
    }
}

/// Bounds of the parameter kinds (see the module documentation for the reasons).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields, default)]
pub struct Bounds {
    /// σ²g of the Local and Matricial filters.
    pub sigma2_g: (f64, f64),
    /// σ²g of the Markovian filter, whose segments can be carried by the joint rows: it
    /// needs room above `sigma2_g` to let go of a segment's gyro altogether.
    pub markovian_sigma2_g: (f64, f64),
    pub sigma2_bg: (f64, f64),
    pub tau_g: (f64, f64),
    pub sigma2_a: (f64, f64),
    pub zeta: (f64, f64),
    pub sigma2_e: (f64, f64),
    pub p_theta: (f64, f64),
    pub kappa: (f64, f64),
    /// kᵢ of the complementary filter with a bias integrator, s⁻².
    pub ki: (f64, f64),
    /// ρ₀ of the soft filter, m/s².
    pub rho0: (f64, f64),
    /// ω₀ of the soft filter, deg/s.
    pub omega0: (f64, f64),
    /// τ_lp of the lp-local filter, s.
    pub tau_lp: (f64, f64),
    /// σ²_lp of the lp-local filter, deg².
    pub sigma2_lp: (f64, f64),
}

impl Default for Bounds {
    fn default() -> Self {
        Self {
            sigma2_g: (1e-7, 1e4),
            markovian_sigma2_g: (1e-7, 1e6),
            sigma2_bg: (1e-10, 1e1),
            tau_g: (0.02, 1e4),
            sigma2_a: (1e-3, 1e4),
            zeta: (0.01, 20.0),
            sigma2_e: (1e-5, 1e2),
            p_theta: (1e-3, 1e3),
            kappa: (1e-4, 1.0),
            ki: (1e-6, 1e2),
            rho0: (1e-3, 1e2),
            omega0: (1e-1, 1e4),
            tau_lp: (0.1, 30.0),
            sigma2_lp: (1e-4, 1e4),
        }
    }
}

impl Bounds {
    /// Each bound pair must be finite, ordered, and positive where the scale is logarithmic.
    pub fn check(&self) -> Result<(), String> {
        let all = [
            ("sigma2_g", self.sigma2_g, true),
            ("markovian_sigma2_g", self.markovian_sigma2_g, true),
            ("sigma2_bg", self.sigma2_bg, true),
            ("tau_g", self.tau_g, true),
            ("sigma2_a", self.sigma2_a, true),
            ("zeta", self.zeta, false),
            ("sigma2_e", self.sigma2_e, true),
            ("p_theta", self.p_theta, true),
            ("kappa", self.kappa, true),
            ("ki", self.ki, true),
            ("rho0", self.rho0, true),
            ("omega0", self.omega0, true),
            ("tau_lp", self.tau_lp, true),
            ("sigma2_lp", self.sigma2_lp, true),
        ];
        for (name, (lo, hi), log) in all {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(format!("bounds.{name}: expected finite lo < hi, found ({lo}, {hi})"));
            }
            if (log || name == "zeta") && lo <= 0.0 {
                return Err(format!("bounds.{name}: the lower bound must be positive, found {lo}"));
            }
        }
        if self.kappa.1 > 1.0 {
            return Err(format!("bounds.kappa: the upper bound must be at most 1, found {}", self.kappa.1));
        }
        Ok(())
    }
}

/// The search space of one filter on a trial with given segments and joints.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct FilterSpace {
    pub kind: FilterKind,
    pub segments: Vec<String>,
    pub joints: Vec<String>,
    pub tune_p_theta: bool,
    pub space: ParameterSpace,
}

impl FilterSpace {
    pub fn new(kind: FilterKind, segments: &[String], joints: &[String], bounds: &Bounds, tune_p_theta: bool) -> Self {
        let def = |name: String, (lo, hi): (f64, f64), scale| ParameterDef { name, lo, hi, scale };
        let mut p = Vec::new();
        let sigma2_g = if kind.is_markovian() { bounds.markovian_sigma2_g } else { bounds.sigma2_g };
        let kalman_model = |p: &mut Vec<ParameterDef>, s: &str| {
            p.push(def(format!("{s}.sigma2_g"), sigma2_g, Scale::Log));
            p.push(def(format!("{s}.sigma2_bg"), bounds.sigma2_bg, Scale::Log));
            p.push(def(format!("{s}.tau_g"), bounds.tau_g, Scale::Log));
            p.push(def(format!("{s}.sigma2_a"), bounds.sigma2_a, Scale::Log));
        };
        match kind {
            FilterKind::Local | FilterKind::Matricial | FilterKind::LocalRts | FilterKind::MatricialRts => {
                for s in segments {
                    kalman_model(&mut p, s);
                    p.push(def(format!("{s}.zeta"), bounds.zeta, Scale::Linear));
                }
            }
            FilterKind::Markovian | FilterKind::MarkovianRts => {
                for s in segments {
                    kalman_model(&mut p, s);
                }
                for j in joints {
                    p.push(def(format!("{j}.sigma2_e"), bounds.sigma2_e, Scale::Log));
                }
                p.push(def("zeta".into(), bounds.zeta, Scale::Linear));
            }
            FilterKind::Complementary => {
                for s in segments {
                    p.push(def(format!("{s}.kappa"), bounds.kappa, Scale::Log));
                    p.push(def(format!("{s}.zeta"), bounds.zeta, Scale::Linear));
                }
            }
            FilterKind::Soft | FilterKind::SoftRts => {
                for s in segments {
                    kalman_model(&mut p, s);
                    p.push(def(format!("{s}.rho0"), bounds.rho0, Scale::Log));
                    p.push(def(format!("{s}.omega0"), bounds.omega0, Scale::Log));
                }
            }
            FilterKind::LpLocal | FilterKind::LpLocalRts => {
                for s in segments {
                    kalman_model(&mut p, s);
                    p.push(def(format!("{s}.zeta"), bounds.zeta, Scale::Linear));
                    p.push(def(format!("{s}.tau_lp"), bounds.tau_lp, Scale::Log));
                    p.push(def(format!("{s}.sigma2_lp"), bounds.sigma2_lp, Scale::Log));
                }
            }
            FilterKind::ComplementaryPi => {
                for s in segments {
                    p.push(def(format!("{s}.kappa"), bounds.kappa, Scale::Log));
                    p.push(def(format!("{s}.ki"), bounds.ki, Scale::Log));
                    p.push(def(format!("{s}.zeta"), bounds.zeta, Scale::Linear));
                }
            }
        }
        let tune_p_theta = tune_p_theta && kind.is_kalman();
        if tune_p_theta {
            p.push(def("p_theta".into(), bounds.p_theta, Scale::Log));
        }
        Self {
            kind,
            segments: segments.to_vec(),
            joints: joints.to_vec(),
            tune_p_theta,
            space: ParameterSpace { parameters: p },
        }
    }

    pub fn dimension(&self) -> usize {
        self.space.dimension()
    }

    /// Genes → typed parameters.
    pub fn params(&self, genes: &[f64]) -> FilterParams {
        self.params_from_values(&self.space.decode(genes))
    }

    /// Parameter values, in the order of [`FilterSpace::space`] (not limited to the bounds)
    /// → typed parameters.
    pub fn params_from_values(&self, v: &[f64]) -> FilterParams {
        assert_eq!(v.len(), self.dimension(), "one value per parameter");
        let n = self.segments.len();
        let model =
            |o: usize| SegmentModel { sigma2_g: v[o], sigma2_bg: v[o + 1], tau_g: v[o + 2], sigma2_a: v[o + 3] };
        let p_theta = self.tune_p_theta.then(|| v[v.len() - 1]);
        match self.kind {
            FilterKind::Local | FilterKind::Matricial | FilterKind::LocalRts | FilterKind::MatricialRts => {
                let segments = (0..n).map(|i| GatedSegmentModel { model: model(5 * i), zeta: v[5 * i + 4] }).collect();
                match self.kind {
                    FilterKind::Local => FilterParams::Local { segments, p_theta },
                    FilterKind::Matricial => FilterParams::Matricial { segments, p_theta },
                    FilterKind::LocalRts => FilterParams::LocalRts { segments, p_theta },
                    _ => FilterParams::MatricialRts { segments, p_theta },
                }
            }
            FilterKind::Markovian | FilterKind::MarkovianRts => {
                let segments = (0..n).map(|i| model(4 * i)).collect();
                let sigma2_e = (0..self.joints.len()).map(|j| v[4 * n + j]).collect();
                let zeta = v[4 * n + self.joints.len()];
                if self.kind == FilterKind::Markovian {
                    FilterParams::Markovian { segments, sigma2_e, zeta, p_theta }
                } else {
                    FilterParams::MarkovianRts { segments, sigma2_e, zeta, p_theta }
                }
            }
            FilterKind::Complementary => FilterParams::Complementary {
                segments: (0..n).map(|i| ComplementarySegment { kappa: v[2 * i], zeta: v[2 * i + 1] }).collect(),
            },
            FilterKind::Soft | FilterKind::SoftRts => {
                let segments = (0..n)
                    .map(|i| SoftSegmentModel { model: model(6 * i), rho0: v[6 * i + 4], omega0: v[6 * i + 5] })
                    .collect();
                if self.kind == FilterKind::Soft {
                    FilterParams::Soft { segments, p_theta }
                } else {
                    FilterParams::SoftRts { segments, p_theta }
                }
            }
            FilterKind::LpLocal | FilterKind::LpLocalRts => {
                let segments = (0..n)
                    .map(|i| LpSegmentModel {
                        model: model(7 * i),
                        zeta: v[7 * i + 4],
                        tau_lp: v[7 * i + 5],
                        sigma2_lp: v[7 * i + 6],
                    })
                    .collect();
                if self.kind == FilterKind::LpLocal {
                    FilterParams::LpLocal { segments, p_theta }
                } else {
                    FilterParams::LpLocalRts { segments, p_theta }
                }
            }
            FilterKind::ComplementaryPi => FilterParams::ComplementaryPi {
                segments: (0..n)
                    .map(|i| ComplementaryPiSegment { kappa: v[3 * i], ki: v[3 * i + 1], zeta: v[3 * i + 2] })
                    .collect(),
            },
        }
    }

    /// Typed parameters → genes (values outside the bounds are clamped).
    pub fn genes(&self, params: &FilterParams) -> Vec<f64> {
        let mut values = Vec::with_capacity(self.dimension());
        let push_model =
            |values: &mut Vec<f64>, m: &SegmentModel| values.extend([m.sigma2_g, m.sigma2_bg, m.tau_g, m.sigma2_a]);
        match params {
            FilterParams::Local { segments, .. }
            | FilterParams::Matricial { segments, .. }
            | FilterParams::LocalRts { segments, .. }
            | FilterParams::MatricialRts { segments, .. } => {
                for s in segments {
                    push_model(&mut values, &s.model);
                    values.push(s.zeta);
                }
            }
            FilterParams::Markovian { segments, sigma2_e, zeta, .. }
            | FilterParams::MarkovianRts { segments, sigma2_e, zeta, .. } => {
                for s in segments {
                    push_model(&mut values, s);
                }
                values.extend(sigma2_e);
                values.push(*zeta);
            }
            FilterParams::Complementary { segments } => {
                for s in segments {
                    values.extend([s.kappa, s.zeta]);
                }
            }
            FilterParams::ComplementaryPi { segments } => {
                for s in segments {
                    values.extend([s.kappa, s.ki, s.zeta]);
                }
            }
            FilterParams::Soft { segments, .. } | FilterParams::SoftRts { segments, .. } => {
                for s in segments {
                    push_model(&mut values, &s.model);
                    values.extend([s.rho0, s.omega0]);
                }
            }
            FilterParams::LpLocal { segments, .. } | FilterParams::LpLocalRts { segments, .. } => {
                for s in segments {
                    push_model(&mut values, &s.model);
                    values.extend([s.zeta, s.tau_lp, s.sigma2_lp]);
                }
            }
        }
        if self.tune_p_theta {
            values.push(params.p_theta().unwrap_or(crate::filters::InitialCovariance::default().p_theta));
        }
        self.space.parameters.iter().zip(values).map(|(p, v)| p.encode(v)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn genes_round_trip_through_parameters() {
        let segs: Vec<String> = ["trunk", "thigh", "shank", "foot"].map(String::from).to_vec();
        let joints: Vec<String> = ["hip", "knee", "ankle"].map(String::from).to_vec();
        for kind in FilterKind::ALL {
            let space = FilterSpace::new(kind, &segs, &joints, &Bounds::default(), true);
            let genes: Vec<f64> = (0..space.dimension()).map(|i| (i as f64 * 0.137).fract()).collect();
            let back = space.genes(&space.params(&genes));
            for (a, b) in genes.iter().zip(&back) {
                assert!((a - b).abs() < 1e-12, "{kind}");
            }
            assert!(space.params(&genes).check(4, 3).is_ok());
        }
    }

    #[test]
    fn log_scale_maps_midpoint_to_geometric_mean() {
        let p = ParameterDef { name: "x".into(), lo: 1e-4, hi: 1.0, scale: Scale::Log };
        assert!((p.decode(0.5) - 1e-2).abs() < 1e-15);
        assert_eq!(p.decode(0.0), 1e-4);
        assert_eq!(p.decode(1.0), 1.0);
    }
}
