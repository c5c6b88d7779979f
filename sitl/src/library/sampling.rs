//! Airframe sampling for the policy library (paper §IV-A, Fig. 5): each
//! rotor's position uniform in the volume of a cone stump around its
//! nominal arm direction (arm length in `[arm_min_m, arm_max_m]`, within
//! `cone_half_angle_deg` of the nominal direction), each rotor axis uniform
//! on the cap within `axis_tilt_max_deg` of body z, the nominal airframe's
//! mass, rotor constants, spin directions and motor order. Around each base
//! airframe, close neighbours: every axis within `neighbour_axis_deg` and
//! every position within `neighbour_position_m` of the base's, themselves
//! inside the bounds above.
//!
//! A sample is kept only when its file is one `wrenchpilot check` accepts
//! (it is written and read back through the airframe loader), it hovers
//! with every rotor keeping `min_hover_margin` of its range, it has
//! `min_tilt_torque_nm` about body x and y and `min_yaw_torque_nm` about z
//! in both directions at hover (QP expert), and no two rotors are closer
//! than `min_rotor_separation_m`. Rejections are counted by reason.
//!
//! Reproducible: base k of a family draws from its own generator seeded by
//! (seed, family, k), neighbour j of it from (seed, family, k, j), so a
//! sample does not change when more are asked for.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Vector3, Vector6};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use wrenchpilot::Airframe;
use wrenchpilot::airframe::{AirframeParams, RotorParams, SpinParam};
use wrenchpilot::allocation::{AllocationProblem, Allocator, Flyability, QpExpert};
use wrenchpilot::wrench::Wrench;

/// `params/sampling.toml`.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SamplingConfig {
    /// Shortest arm, m.
    pub arm_min_m: f64,
    /// Longest arm, m.
    pub arm_max_m: f64,
    /// Half-angle of the cone around each nominal arm direction, degrees.
    pub cone_half_angle_deg: f64,
    /// Largest angle of a rotor axis from body z, degrees.
    pub axis_tilt_max_deg: f64,
    /// Largest change of a rotor axis from base to neighbour, degrees.
    pub neighbour_axis_deg: f64,
    /// Largest change of a rotor position from base to neighbour, m.
    pub neighbour_position_m: f64,
    /// Least headroom every rotor keeps at hover, fraction of its range.
    pub min_hover_margin: f64,
    /// Torque about body x and about body y the airframe must reach, each
    /// way, while hovering, N·m.
    pub min_tilt_torque_nm: f64,
    /// Torque about body z it must reach, each way, while hovering, N·m.
    pub min_yaw_torque_nm: f64,
    /// Smallest distance between two rotor centres, m.
    pub min_rotor_separation_m: f64,
    /// Draws allowed per accepted sample before giving up.
    pub max_attempts: usize,
    /// The families, by name.
    pub family: BTreeMap<String, FamilyConfig>,
}

/// One family: the nominal airframe whose arm directions, mass, rotor
/// constants, spins and order the samples take.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FamilyConfig {
    /// The nominal airframe file (relative paths: from the sampling file's
    /// directory's parent, the repository root).
    pub nominal: PathBuf,
}

/// Why sampling settings or a family cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum SamplingError {
    /// The settings file.
    #[error("{path}: {message}")]
    Config {
        /// The file.
        path: PathBuf,
        /// What is wrong (names the key).
        message: String,
    },
    /// A nominal airframe.
    #[error(transparent)]
    Airframe(#[from] wrenchpilot::AirframeError),
    /// No family of that name.
    #[error("no family `{name}` in the sampling settings (have: {have})")]
    UnknownFamily {
        /// Asked for.
        name: String,
        /// Defined.
        have: String,
    },
    /// Too many rejections in a row.
    #[error(
        "family `{family}`: no acceptable sample in {attempts} draws for {what} (rejections: {rejections:?}); the bounds or checks are too tight"
    )]
    Exhausted {
        /// The family.
        family: String,
        /// Which sample.
        what: String,
        /// Draws made.
        attempts: usize,
        /// Why they were rejected.
        rejections: BTreeMap<String, u64>,
    },
}

impl SamplingConfig {
    /// Reads and checks the settings; nominal paths are resolved against
    /// `root`.
    pub fn load(path: &Path, root: &Path) -> Result<Self, SamplingError> {
        let err = |message: String| SamplingError::Config {
            path: path.to_path_buf(),
            message,
        };
        let text =
            wrenchpilot::files::read_bounded_string(path, wrenchpilot::files::TEXT_FILE_LIMIT)
                .map_err(|e| err(format!("cannot read: {e}")))?;
        let mut c: SamplingConfig = toml::from_str(&text).map_err(|e| err(e.to_string()))?;
        c.validate().map_err(err)?;
        for f in c.family.values_mut() {
            if f.nominal.is_relative() {
                f.nominal = root.join(&f.nominal);
            }
        }
        Ok(c)
    }

    /// Every value in its range, or what is not.
    pub fn validate(&self) -> Result<(), String> {
        let checks: [(&str, f64, f64, f64); 10] = [
            ("arm_min_m", self.arm_min_m, 0.01, 5.0),
            ("arm_max_m", self.arm_max_m, self.arm_min_m, 5.0),
            ("cone_half_angle_deg", self.cone_half_angle_deg, 0.0, 90.0),
            ("axis_tilt_max_deg", self.axis_tilt_max_deg, 0.0, 90.0),
            ("neighbour_axis_deg", self.neighbour_axis_deg, 0.0, 90.0),
            ("neighbour_position_m", self.neighbour_position_m, 0.0, 1.0),
            ("min_hover_margin", self.min_hover_margin, 0.0, 0.5),
            ("min_tilt_torque_nm", self.min_tilt_torque_nm, 0.0, 100.0),
            ("min_yaw_torque_nm", self.min_yaw_torque_nm, 0.0, 100.0),
            (
                "min_rotor_separation_m",
                self.min_rotor_separation_m,
                0.0,
                5.0,
            ),
        ];
        for (key, v, lo, hi) in checks {
            if !(v.is_finite() && v >= lo && v <= hi) {
                return Err(format!("`{key}` = {v}: must be within [{lo}, {hi}]"));
            }
        }
        if self.max_attempts == 0 {
            return Err("`max_attempts` = 0: must be at least 1".into());
        }
        if self.family.is_empty() {
            return Err("no [family.NAME] table".into());
        }
        Ok(())
    }
}

/// One accepted airframe.
#[derive(Clone, Debug)]
pub struct Sample {
    /// Its parameters (what its file holds).
    pub params: AirframeParams,
    /// Base index within the family.
    pub base: usize,
    /// `None` for a base airframe, `Some(j)` for its neighbour j.
    pub neighbour: Option<usize>,
    /// Draws it took (rejections before it + 1).
    pub attempts: usize,
}

/// What a family's sampling produced.
#[derive(Clone, Debug, Default)]
pub struct SampleSet {
    /// Accepted airframes: each base followed by its neighbours.
    pub samples: Vec<Sample>,
    /// Rejected draws by reason (`hover_margin`, `tilt_authority`,
    /// `yaw_authority`, `rotor_separation`, `not_flyable`, `invalid_file`).
    pub rejected: BTreeMap<String, u64>,
}

/// Samples airframes of one family.
pub struct Sampler {
    config: SamplingConfig,
    family: String,
    family_index: u64,
    nominal: Airframe,
    nominal_params: AirframeParams,
}

impl Sampler {
    /// The sampler of `family`.
    pub fn new(config: &SamplingConfig, family: &str) -> Result<Self, SamplingError> {
        let Some((family_index, f)) = config
            .family
            .iter()
            .enumerate()
            .find(|(_, (name, _))| name.as_str() == family)
            .map(|(k, (_, f))| (k as u64, f))
        else {
            return Err(SamplingError::UnknownFamily {
                name: family.into(),
                have: config.family.keys().cloned().collect::<Vec<_>>().join(", "),
            });
        };
        let nominal = Airframe::load(&f.nominal)?;
        let text = wrenchpilot::files::read_bounded_string(
            &f.nominal,
            wrenchpilot::files::TEXT_FILE_LIMIT,
        )
        .map_err(|source| wrenchpilot::AirframeError::Io {
            file: f.nominal.clone(),
            source,
        })?;
        let nominal_params: AirframeParams =
            toml::from_str(&text).map_err(|e| wrenchpilot::AirframeError::Parse {
                file: f.nominal.clone(),
                message: e.to_string(),
            })?;
        Ok(Sampler {
            config: config.clone(),
            family: family.into(),
            family_index,
            nominal,
            nominal_params,
        })
    }

    /// The nominal airframe.
    pub fn nominal(&self) -> &Airframe {
        &self.nominal
    }

    /// `bases` base airframes with `neighbours` neighbours each.
    pub fn sample(
        &self,
        bases: usize,
        neighbours: usize,
        seed: u64,
    ) -> Result<SampleSet, SamplingError> {
        let mut set = SampleSet::default();
        for k in 0..bases {
            let one = self.sample_one(k, neighbours, seed)?;
            set.samples.extend(one.samples);
            for (r, n) in one.rejected {
                *set.rejected.entry(r).or_default() += n;
            }
        }
        Ok(set)
    }

    /// Base `k` alone with its `neighbours` (the same airframes as in
    /// [`Sampler::sample`]).
    pub fn sample_one(
        &self,
        k: usize,
        neighbours: usize,
        seed: u64,
    ) -> Result<SampleSet, SamplingError> {
        let mut set = SampleSet::default();
        let base = self.draw(seed, k, None, None, &mut set.rejected)?;
        let base_params = base.params.clone();
        set.samples.push(base);
        for j in 0..neighbours {
            let n = self.draw(seed, k, Some(j), Some(&base_params), &mut set.rejected)?;
            set.samples.push(n);
        }
        Ok(set)
    }

    /// The name of base `k` (and neighbour `j`).
    pub fn name(&self, seed: u64, k: usize, j: Option<usize>) -> String {
        match j {
            None => format!("{}_s{seed}_{k:03}", self.family),
            Some(j) => format!("{}_s{seed}_{k:03}_n{j}", self.family),
        }
    }

    fn draw(
        &self,
        seed: u64,
        k: usize,
        j: Option<usize>,
        base: Option<&AirframeParams>,
        rejected: &mut BTreeMap<String, u64>,
    ) -> Result<Sample, SamplingError> {
        let stream = mix(&[
            seed,
            self.family_index,
            k as u64,
            j.map_or(0, |j| j as u64 + 1),
        ]);
        let mut rng = StdRng::seed_from_u64(stream);
        let name = self.name(seed, k, j);
        let mut local = BTreeMap::new();
        for attempt in 1..=self.config.max_attempts {
            let params = match base {
                None => self.base_params(&name, &mut rng),
                Some(b) => self.neighbour_params(&name, b, &mut rng),
            };
            match self.judge(&params) {
                Ok(()) => {
                    for (r, n) in local {
                        *rejected.entry(r).or_default() += n;
                    }
                    return Ok(Sample {
                        params,
                        base: k,
                        neighbour: j,
                        attempts: attempt,
                    });
                }
                Err(reason) => *local.entry(reason.to_string()).or_default() += 1,
            }
        }
        Err(SamplingError::Exhausted {
            family: self.family.clone(),
            what: name,
            attempts: self.config.max_attempts,
            rejections: local,
        })
    }

    fn with_rotors(&self, name: &str, rotors: Vec<RotorParams>) -> AirframeParams {
        AirframeParams {
            name: name.into(),
            mass: self.nominal_params.mass,
            // The point-mass model: the sampled arms decide the inertia.
            inertia: None,
            // The nominal's defaults; its per-rotor overrides are not carried:
            // samples share one rotor type.
            rotor_defaults: self.nominal_params.rotor_defaults.clone(),
            rotor: rotors,
        }
    }

    fn base_params(&self, name: &str, rng: &mut StdRng) -> AirframeParams {
        let rotors = self
            .nominal
            .rotors
            .iter()
            .zip(&self.nominal_params.rotor)
            .map(|(r, p)| {
                let arm = Vector3::new(r.position.x, r.position.y, 0.0);
                let direction = if arm.norm() > 1e-9 {
                    arm.normalize()
                } else {
                    Vector3::x()
                };
                let position = self.position_in_cone(&direction, rng);
                let axis = on_cap(
                    &Vector3::z(),
                    self.config.axis_tilt_max_deg.to_radians(),
                    rng,
                );
                rotor(position, axis, p.spin)
            })
            .collect();
        self.with_rotors(name, rotors)
    }

    fn neighbour_params(
        &self,
        name: &str,
        base: &AirframeParams,
        rng: &mut StdRng,
    ) -> AirframeParams {
        let rotors = base
            .rotor
            .iter()
            .zip(&self.nominal.rotors)
            .map(|(b, nominal)| {
                let p0 = Vector3::from(b.position);
                let a0 = Vector3::from(b.axis);
                let arm = Vector3::new(nominal.position.x, nominal.position.y, 0.0).normalize();
                // Inside the family's bounds too: redraw until it is.
                let mut position = p0;
                for _ in 0..1000 {
                    let p = p0 + in_ball(self.config.neighbour_position_m, rng);
                    if self.in_cone(&arm, &p) {
                        position = p;
                        break;
                    }
                }
                let mut axis = a0;
                for _ in 0..1000 {
                    let a = on_cap(&a0, self.config.neighbour_axis_deg.to_radians(), rng);
                    if a.z.clamp(-1.0, 1.0).acos() <= self.config.axis_tilt_max_deg.to_radians() {
                        axis = a;
                        break;
                    }
                }
                rotor(position, axis, b.spin)
            })
            .collect();
        self.with_rotors(name, rotors)
    }

    /// Uniform in the volume of the cone stump around `direction`.
    fn position_in_cone(&self, direction: &Vector3<f64>, rng: &mut StdRng) -> Vector3<f64> {
        let (lo, hi) = (self.config.arm_min_m, self.config.arm_max_m);
        // Volume element r² dr: r³ uniform.
        let r = (lo.powi(3) + rng.random::<f64>() * (hi.powi(3) - lo.powi(3))).cbrt();
        r * on_cap(direction, self.config.cone_half_angle_deg.to_radians(), rng)
    }

    /// Whether `p` is inside the cone stump around `direction`.
    pub fn in_cone(&self, direction: &Vector3<f64>, p: &Vector3<f64>) -> bool {
        let r = p.norm();
        r >= self.config.arm_min_m - 1e-12
            && r <= self.config.arm_max_m + 1e-12
            && (p.dot(direction) / r).clamp(-1.0, 1.0).acos()
                <= self.config.cone_half_angle_deg.to_radians() + 1e-12
    }

    /// The nominal arm direction of rotor `i` (horizontal unit vector).
    pub fn arm_direction(&self, i: usize) -> Vector3<f64> {
        let p = self.nominal.rotors[i].position;
        Vector3::new(p.x, p.y, 0.0).normalize()
    }

    /// The checks of the module docs; the reason of the first that fails.
    fn judge(&self, params: &AirframeParams) -> Result<(), &'static str> {
        let text = airframe_toml(params, "");
        let af =
            Airframe::from_toml_str(&text, Path::new(&params.name)).map_err(|_| "invalid_file")?;
        let rotors = &af.rotors;
        for a in 0..rotors.len() {
            for b in a + 1..rotors.len() {
                if (rotors[a].position - rotors[b].position).norm()
                    < self.config.min_rotor_separation_m
                {
                    return Err("rotor_separation");
                }
            }
        }
        let fly = Flyability::of(&af).map_err(|_| "not_flyable")?;
        if fly.torque_rank < 3
            || fly.hover_residual > wrenchpilot::allocation::HOVER_RESIDUAL_TOLERANCE
        {
            return Err("not_flyable");
        }
        if fly.hover_margin < self.config.min_hover_margin {
            return Err("hover_margin");
        }
        // Authority at hover: the torque and the body-z force are held, the
        // lateral force is free (a quad has only four controls, and a
        // tilted one trades torque for some sideways force).
        let base = AllocationProblem::from_airframe(&af);
        let lateral_free = Vector6::new(1e-6, 1e-6, 1.0, 1.0, 1.0, 1.0);
        let mut qp = AllocationProblem::with_slack_weights(
            base.effectiveness().clone(),
            base.thrust_min().clone(),
            base.thrust_max().clone(),
            lateral_free,
        )
        .and_then(QpExpert::bounded)
        .map_err(|_| "not_flyable")?;
        let hover = Vector3::from(fly.hover_direction) * af.weight();
        let reach = |qp: &mut QpExpert, torque: Vector3<f64>| {
            qp.allocate(&Wrench::from_parts(hover, torque))
                .map(|a| {
                    let miss = a.unallocated.0;
                    miss.fixed_rows::<4>(2).norm() <= 1e-6
                })
                .unwrap_or(false)
        };
        for axis in [Vector3::x(), Vector3::y()] {
            for sign in [1.0, -1.0] {
                if !reach(&mut qp, sign * self.config.min_tilt_torque_nm * axis) {
                    return Err("tilt_authority");
                }
            }
        }
        for sign in [1.0, -1.0] {
            if !reach(&mut qp, sign * self.config.min_yaw_torque_nm * Vector3::z()) {
                return Err("yaw_authority");
            }
        }
        Ok(())
    }
}

/// A rotor at `position` with `axis`, the defaults for the rest.
fn rotor(position: Vector3<f64>, axis: Vector3<f64>, spin: SpinParam) -> RotorParams {
    let round = |v: f64| (v * 1e12).round() / 1e12;
    let axis = axis.normalize();
    RotorParams {
        position: [round(position.x), round(position.y), round(position.z)],
        axis: [axis.x, axis.y, axis.z],
        spin,
        thrust_min: None,
        thrust_max: None,
        torque_coeff: None,
        thrust_coeff: None,
        time_constant: None,
        rotor_mass: None,
    }
}

/// Uniform on the spherical cap of half-angle `half` around unit `center`.
pub fn on_cap(center: &Vector3<f64>, half: f64, rng: &mut impl Rng) -> Vector3<f64> {
    let c = center.normalize();
    let cos_t = 1.0 - rng.random::<f64>() * (1.0 - half.cos());
    let sin_t = (1.0 - cos_t * cos_t).max(0.0).sqrt();
    let phi = std::f64::consts::TAU * rng.random::<f64>();
    let helper = if c.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = c.cross(&helper).normalize();
    let e2 = c.cross(&e1);
    cos_t * c + sin_t * (phi.cos() * e1 + phi.sin() * e2)
}

/// Uniform in the ball of radius `radius`.
pub fn in_ball(radius: f64, rng: &mut impl Rng) -> Vector3<f64> {
    let d = on_cap(&Vector3::z(), std::f64::consts::PI, rng);
    radius * rng.random::<f64>().cbrt() * d
}

/// SplitMix64 over a sequence: one well-mixed seed per (seed, family, …).
fn mix(parts: &[u64]) -> u64 {
    parts.iter().fold(0x6A09_E667_F3BC_C908u64, |h, &p| {
        let mut z = h ^ p.wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    })
}

/// The airframe file of `params`, `header` (comment lines) first.
pub fn airframe_toml(params: &AirframeParams, header: &str) -> String {
    let body = toml::to_string(params).expect("airframe parameters serialize");
    format!("{header}{body}")
}
