//! Filter parameters (the names match SPEC §6) and the pinned conventions every result
//! carries.
//!
//! Units: σ²g in deg²/s and σ²bg in deg²/s³ (intensities of the continuous white noises
//! driving Δθ and Δb; the discrete Q is `T·diag(σ²g, σ²bg)` because G = √T·I), τg in s,
//! σ²a and σ²e in deg², ζ in m/s², p_θ in deg², p_b in deg²/s².

use serde::{Deserialize, Serialize};

/// The filters kftune tunes. Lower-case names are the CLI/API contract (SPEC §13).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "lowercase")]
pub enum FilterKind {
    /// One independent two-state filter per segment.
    Local,
    /// All IMUs in one filter; updates when at least two are reliable.
    Matricial,
    /// Markov jump linear system: the most reliable IMU plus the joint sensors.
    Markovian,
    /// The simple peer: a 1-D complementary filter per segment with the same ζ gating.
    Complementary,
    /// The complementary filter with a gyro-bias integrator (a PI correction).
    #[serde(rename = "complementary-pi")]
    ComplementaryPi,
    /// The Local filter with soft accelerometer gating: R grows with ρ and the angular rate.
    Soft,
    /// The Local filter plus a second row every step: the accelerometer low-passed in the
    /// gyro's almost-inertial frame (VQF's idea in one dimension), with its lag modelled.
    #[serde(rename = "lp-local")]
    LpLocal,
    /// The Local filter with Rauch–Tung–Striebel smoothing (offline, not causal).
    #[serde(rename = "local-rts")]
    LocalRts,
    /// The Matricial filter with Rauch–Tung–Striebel smoothing (offline, not causal).
    #[serde(rename = "matricial-rts")]
    MatricialRts,
    /// The Markovian filter with Rauch–Tung–Striebel smoothing (offline, not causal).
    #[serde(rename = "markovian-rts")]
    MarkovianRts,
    /// The soft filter with Rauch–Tung–Striebel smoothing (offline, not causal).
    #[serde(rename = "soft-rts")]
    SoftRts,
    /// The lp-local filter with Rauch–Tung–Striebel smoothing (offline, not causal).
    #[serde(rename = "lp-local-rts")]
    LpLocalRts,
}

impl FilterKind {
    /// Every filter kftune has (`--filters all`).
    pub const ALL: [FilterKind; 12] = [
        FilterKind::Local,
        FilterKind::Matricial,
        FilterKind::Markovian,
        FilterKind::Complementary,
        FilterKind::ComplementaryPi,
        FilterKind::Soft,
        FilterKind::LpLocal,
        FilterKind::LocalRts,
        FilterKind::MatricialRts,
        FilterKind::MarkovianRts,
        FilterKind::SoftRts,
        FilterKind::LpLocalRts,
    ];
    /// The filters a study tunes when it names none: the paper's three and its simple peer.
    pub const DEFAULT: [FilterKind; 4] =
        [FilterKind::Local, FilterKind::Matricial, FilterKind::Markovian, FilterKind::Complementary];
    /// The three Kalman filters of the paper.
    pub const KALMAN: [FilterKind; 3] = [FilterKind::Local, FilterKind::Matricial, FilterKind::Markovian];

    pub fn name(self) -> &'static str {
        match self {
            FilterKind::Local => "local",
            FilterKind::Matricial => "matricial",
            FilterKind::Markovian => "markovian",
            FilterKind::Complementary => "complementary",
            FilterKind::ComplementaryPi => "complementary-pi",
            FilterKind::Soft => "soft",
            FilterKind::LocalRts => "local-rts",
            FilterKind::MatricialRts => "matricial-rts",
            FilterKind::MarkovianRts => "markovian-rts",
            FilterKind::LpLocal => "lp-local",
            FilterKind::SoftRts => "soft-rts",
            FilterKind::LpLocalRts => "lp-local-rts",
        }
    }

    /// Whether the filter can run on a trial with `segments` segments and `joints` joints:
    /// the Markovian filter and its smoother need joints and at most
    /// `MARKOVIAN_MAX_SEGMENTS` segments; the Matricial filter and its smoother need two
    /// segments, because they update only when at least two IMUs are reliable (SPEC §6), so
    /// on one segment they would be gyro-only.
    pub fn supports(self, segments: usize, joints: usize) -> bool {
        match self {
            FilterKind::Markovian | FilterKind::MarkovianRts => {
                joints > 0 && segments <= super::kernels::MARKOVIAN_MAX_SEGMENTS
            }
            FilterKind::Matricial | FilterKind::MatricialRts => segments >= 2,
            FilterKind::Local
            | FilterKind::Complementary
            | FilterKind::ComplementaryPi
            | FilterKind::Soft
            | FilterKind::LpLocal
            | FilterKind::LocalRts
            | FilterKind::SoftRts
            | FilterKind::LpLocalRts => true,
        }
    }

    /// The Markovian filter or its smoother: the filters that read the joint sensors.
    pub fn is_markovian(self) -> bool {
        matches!(self, FilterKind::Markovian | FilterKind::MarkovianRts)
    }

    /// Whether the filter is a Kalman filter (it has a covariance, and so a tunable initial
    /// p_θ) rather than a complementary peer. Exhaustive, without a wildcard, so that a new
    /// filter has to be placed here (and so in Table 1's blocks) to compile.
    pub fn is_kalman(self) -> bool {
        match self {
            FilterKind::Local
            | FilterKind::Matricial
            | FilterKind::Markovian
            | FilterKind::Soft
            | FilterKind::LpLocal
            | FilterKind::LocalRts
            | FilterKind::MatricialRts
            | FilterKind::SoftRts
            | FilterKind::MarkovianRts
            | FilterKind::LpLocalRts => true,
            FilterKind::Complementary | FilterKind::ComplementaryPi => false,
        }
    }

    /// Whether the filter is a Rauch–Tung–Striebel smoother (offline: not causal).
    pub fn is_smoother(self) -> bool {
        matches!(
            self,
            FilterKind::LocalRts
                | FilterKind::MatricialRts
                | FilterKind::MarkovianRts
                | FilterKind::SoftRts
                | FilterKind::LpLocalRts
        )
    }
}

impl std::fmt::Display for FilterKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for FilterKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        FilterKind::ALL.into_iter().find(|k| k.name() == s).ok_or_else(|| {
            let names: Vec<&str> = FilterKind::ALL.iter().map(|k| k.name()).collect();
            format!("unknown filter {s:?}; expected one of {}", names.join(", "))
        })
    }
}

/// The error-state model of one segment: process noises, correlation time, accelerometer noise.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct SegmentModel {
    /// σ²g, deg²/s.
    pub sigma2_g: f64,
    /// σ²bg, deg²/s³.
    pub sigma2_bg: f64,
    /// τg, s.
    pub tau_g: f64,
    /// σ²a, deg².
    pub sigma2_a: f64,
}

/// A segment's model with its own accelerometer threshold (Local and Matricial).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct GatedSegmentModel {
    #[serde(flatten)]
    pub model: SegmentModel,
    /// ζ, m/s².
    pub zeta: f64,
}

/// One segment of the complementary filter.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct ComplementarySegment {
    /// κ ∈ (0, 1]: the fraction of the accelerometer–estimate difference taken at a reliable step.
    pub kappa: f64,
    /// ζ, m/s².
    pub zeta: f64,
}

/// One segment of the complementary filter with a bias integrator.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ComplementaryPiSegment {
    /// κ ∈ (0, 1]: the proportional fraction of the accelerometer–estimate difference.
    pub kappa: f64,
    /// kᵢ, 1/s²: the integral gain; a reliable step changes the bias estimate by kᵢ·T·e.
    pub ki: f64,
    /// ζ, m/s².
    pub zeta: f64,
}

/// One segment of the `soft` filter: the Local model and the two scales of its soft gating.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct SoftSegmentModel {
    #[serde(flatten)]
    pub model: SegmentModel,
    /// ρ₀, m/s²: R doubles when ρ reaches ρ₀.
    pub rho0: f64,
    /// ω₀, deg/s: R doubles when the sagittal rate reaches ω₀.
    pub omega0: f64,
}

/// One segment of the `lp-local` filter: the Local model and gate, and the low-passed row.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct LpSegmentModel {
    #[serde(flatten)]
    pub model: SegmentModel,
    /// ζ of the raw accelerometer row, m/s².
    pub zeta: f64,
    /// τ_lp, s: the time constant of the low-pass in the gyro frame (VQF's τ_acc).
    pub tau_lp: f64,
    /// σ²_lp, deg²: the variance of the low-passed row once the low-pass has warmed up.
    pub sigma2_lp: f64,
}

/// A filter's tunable parameters. Segment and joint vectors follow the trial's order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "filter", rename_all = "lowercase", deny_unknown_fields)]
pub enum FilterParams {
    Local {
        segments: Vec<GatedSegmentModel>,
        /// p_θ, when tuned (otherwise the conventions' P₀ applies).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        p_theta: Option<f64>,
    },
    Matricial {
        segments: Vec<GatedSegmentModel>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        p_theta: Option<f64>,
    },
    Markovian {
        segments: Vec<SegmentModel>,
        /// σ²e per joint, deg².
        sigma2_e: Vec<f64>,
        /// One ζ for the most reliable IMU, m/s².
        zeta: f64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        p_theta: Option<f64>,
    },
    Complementary {
        segments: Vec<ComplementarySegment>,
    },
    #[serde(rename = "complementary-pi")]
    ComplementaryPi {
        segments: Vec<ComplementaryPiSegment>,
    },
    #[serde(rename = "local-rts")]
    LocalRts {
        segments: Vec<GatedSegmentModel>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        p_theta: Option<f64>,
    },
    #[serde(rename = "matricial-rts")]
    MatricialRts {
        segments: Vec<GatedSegmentModel>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        p_theta: Option<f64>,
    },
    /// The Markovian filter's parameters (its smoother tunes the same ones).
    #[serde(rename = "markovian-rts")]
    MarkovianRts {
        segments: Vec<SegmentModel>,
        /// σ²e per joint, deg².
        sigma2_e: Vec<f64>,
        /// One ζ for the most reliable IMU, m/s².
        zeta: f64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        p_theta: Option<f64>,
    },
    Soft {
        segments: Vec<SoftSegmentModel>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        p_theta: Option<f64>,
    },
    #[serde(rename = "lp-local")]
    LpLocal {
        segments: Vec<LpSegmentModel>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        p_theta: Option<f64>,
    },
    #[serde(rename = "soft-rts")]
    SoftRts {
        segments: Vec<SoftSegmentModel>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        p_theta: Option<f64>,
    },
    #[serde(rename = "lp-local-rts")]
    LpLocalRts {
        segments: Vec<LpSegmentModel>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        p_theta: Option<f64>,
    },
}

impl FilterParams {
    pub fn kind(&self) -> FilterKind {
        match self {
            FilterParams::Local { .. } => FilterKind::Local,
            FilterParams::Matricial { .. } => FilterKind::Matricial,
            FilterParams::Markovian { .. } => FilterKind::Markovian,
            FilterParams::Complementary { .. } => FilterKind::Complementary,
            FilterParams::ComplementaryPi { .. } => FilterKind::ComplementaryPi,
            FilterParams::Soft { .. } => FilterKind::Soft,
            FilterParams::LocalRts { .. } => FilterKind::LocalRts,
            FilterParams::MatricialRts { .. } => FilterKind::MatricialRts,
            FilterParams::MarkovianRts { .. } => FilterKind::MarkovianRts,
            FilterParams::LpLocal { .. } => FilterKind::LpLocal,
            FilterParams::SoftRts { .. } => FilterKind::SoftRts,
            FilterParams::LpLocalRts { .. } => FilterKind::LpLocalRts,
        }
    }

    pub fn segment_count(&self) -> usize {
        match self {
            FilterParams::Local { segments, .. }
            | FilterParams::Matricial { segments, .. }
            | FilterParams::LocalRts { segments, .. }
            | FilterParams::MatricialRts { segments, .. } => segments.len(),
            FilterParams::Markovian { segments, .. } | FilterParams::MarkovianRts { segments, .. } => segments.len(),
            FilterParams::Complementary { segments } => segments.len(),
            FilterParams::ComplementaryPi { segments } => segments.len(),
            FilterParams::Soft { segments, .. } | FilterParams::SoftRts { segments, .. } => segments.len(),
            FilterParams::LpLocal { segments, .. } | FilterParams::LpLocalRts { segments, .. } => segments.len(),
        }
    }

    /// p_θ if tuned.
    pub fn p_theta(&self) -> Option<f64> {
        match self {
            FilterParams::Local { p_theta, .. }
            | FilterParams::Matricial { p_theta, .. }
            | FilterParams::Markovian { p_theta, .. }
            | FilterParams::MarkovianRts { p_theta, .. }
            | FilterParams::Soft { p_theta, .. }
            | FilterParams::SoftRts { p_theta, .. }
            | FilterParams::LpLocal { p_theta, .. }
            | FilterParams::LpLocalRts { p_theta, .. }
            | FilterParams::LocalRts { p_theta, .. }
            | FilterParams::MatricialRts { p_theta, .. } => *p_theta,
            FilterParams::Complementary { .. } | FilterParams::ComplementaryPi { .. } => None,
        }
    }

    /// Check values and shapes against a trial with `segments` segments and `joints` joints.
    pub fn check(&self, segments: usize, joints: usize) -> Result<(), String> {
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("{name} must be a positive finite number, found {v}"))
            }
        };
        if self.segment_count() != segments {
            return Err(format!("expected parameters for {segments} segments, found {}", self.segment_count()));
        }
        let check_model = |i: usize, m: &SegmentModel| -> Result<(), String> {
            positive(&format!("segments[{i}].sigma2_g"), m.sigma2_g)?;
            positive(&format!("segments[{i}].sigma2_bg"), m.sigma2_bg)?;
            positive(&format!("segments[{i}].tau_g"), m.tau_g)?;
            positive(&format!("segments[{i}].sigma2_a"), m.sigma2_a)
        };
        match self {
            FilterParams::Local { segments, .. }
            | FilterParams::Matricial { segments, .. }
            | FilterParams::LocalRts { segments, .. }
            | FilterParams::MatricialRts { segments, .. } => {
                for (i, s) in segments.iter().enumerate() {
                    check_model(i, &s.model)?;
                    positive(&format!("segments[{i}].zeta"), s.zeta)?;
                }
            }
            FilterParams::Markovian { segments, sigma2_e, zeta, .. }
            | FilterParams::MarkovianRts { segments, sigma2_e, zeta, .. } => {
                for (i, s) in segments.iter().enumerate() {
                    check_model(i, s)?;
                }
                if sigma2_e.len() != joints {
                    return Err(format!("expected σ²e for {joints} joints, found {}", sigma2_e.len()));
                }
                if joints == 0 {
                    return Err("the Markovian filter needs joint sensors; the trial has none".into());
                }
                if segments.len() > super::kernels::MARKOVIAN_MAX_SEGMENTS {
                    return Err(format!(
                        "the Markovian filter supports at most {} segments, the trial has {}",
                        super::kernels::MARKOVIAN_MAX_SEGMENTS,
                        segments.len()
                    ));
                }
                for (j, v) in sigma2_e.iter().enumerate() {
                    positive(&format!("sigma2_e[{j}]"), *v)?;
                }
                positive("zeta", *zeta)?;
            }
            FilterParams::Complementary { segments } => {
                for (i, s) in segments.iter().enumerate() {
                    if !(s.kappa > 0.0 && s.kappa <= 1.0) {
                        return Err(format!("segments[{i}].kappa must be in (0, 1], found {}", s.kappa));
                    }
                    positive(&format!("segments[{i}].zeta"), s.zeta)?;
                }
            }
            FilterParams::ComplementaryPi { segments } => {
                for (i, s) in segments.iter().enumerate() {
                    if !(s.kappa > 0.0 && s.kappa <= 1.0) {
                        return Err(format!("segments[{i}].kappa must be in (0, 1], found {}", s.kappa));
                    }
                    positive(&format!("segments[{i}].ki"), s.ki)?;
                    positive(&format!("segments[{i}].zeta"), s.zeta)?;
                }
            }
            FilterParams::Soft { segments, .. } | FilterParams::SoftRts { segments, .. } => {
                for (i, s) in segments.iter().enumerate() {
                    check_model(i, &s.model)?;
                    positive(&format!("segments[{i}].rho0"), s.rho0)?;
                    positive(&format!("segments[{i}].omega0"), s.omega0)?;
                }
            }
            FilterParams::LpLocal { segments, .. } | FilterParams::LpLocalRts { segments, .. } => {
                for (i, s) in segments.iter().enumerate() {
                    check_model(i, &s.model)?;
                    positive(&format!("segments[{i}].zeta"), s.zeta)?;
                    positive(&format!("segments[{i}].tau_lp"), s.tau_lp)?;
                    positive(&format!("segments[{i}].sigma2_lp"), s.sigma2_lp)?;
                }
            }
        }
        if let Some(p) = self.p_theta() {
            positive("p_theta", p)?;
        }
        Ok(())
    }
}

/// What the filters do with an accelerometer that fails the reliability test.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "lowercase")]
pub enum Unreliable {
    /// Leave its row out (only the prediction runs when no row is left) — the paper's prose.
    #[default]
    Skip,
    /// Keep the row with z = 0 — the paper's pseudo-code, to reproduce it literally.
    Zero,
}

/// The initial covariance P₀ = diag(p_θ, p_b) per segment.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct InitialCovariance {
    /// deg² (default 4: a 2° standard deviation, the typical error of an accelerometer angle
    /// taken during gait).
    pub p_theta: f64,
    /// deg²/s² (default 0.25: a 0.5 deg/s residual gyro bias after calibration).
    pub p_b: f64,
}

impl Default for InitialCovariance {
    fn default() -> Self {
        Self { p_theta: 4.0, p_b: 0.25 }
    }
}

/// The conventions that change results by tenths of a degree (SPEC §6); fixed, documented
/// and reported with every result.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct Conventions {
    #[serde(default)]
    pub unreliable: Unreliable,
    #[serde(default)]
    pub p0: InitialCovariance,
    /// How the gyro angle is initialised at the filter's first sample.
    #[serde(default)]
    pub initial_angle: crate::inputs::InitialAngle,
    /// g of the reliability test, m/s².
    #[serde(default = "default_gravity")]
    pub gravity: f64,
    /// The gating comparison: always `ρ ≤ ζ` (reported, not configurable).
    #[serde(default)]
    pub gating: GatingRule,
    /// The gyro integration rule: always trapezoidal (reported, not configurable).
    #[serde(default)]
    pub integration: IntegrationRule,
}

/// The reliability comparison, `ρ ≤ ζ` throughout (the paper mixes ≤ and <).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub enum GatingRule {
    #[default]
    #[serde(rename = "rho <= zeta")]
    LessOrEqual,
}

/// The gyro integration rule (see [`crate::inputs`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub enum IntegrationRule {
    #[default]
    #[serde(rename = "trapezoidal")]
    Trapezoidal,
}

fn default_gravity() -> f64 {
    9.81
}

impl Default for Conventions {
    fn default() -> Self {
        Self {
            unreliable: Unreliable::Skip,
            p0: InitialCovariance::default(),
            initial_angle: crate::inputs::InitialAngle::AtStart,
            gravity: default_gravity(),
            gating: GatingRule::LessOrEqual,
            integration: IntegrationRule::Trapezoidal,
        }
    }
}

impl Conventions {
    /// The input settings these conventions imply.
    pub fn input_config(&self) -> crate::inputs::InputConfig {
        crate::inputs::InputConfig { gravity: self.gravity, initial_angle: self.initial_angle }
    }
}
