//! The report of `wrenchpilot check --airframe FILE`: everything a designer
//! wants to see about an airframe before training for it.

use serde::Serialize;

use crate::airframe::Airframe;
use crate::allocation::{AllocationError, AllocationProblem, Flyability, WrenchBox};
use crate::wrench::Axis;

/// The airframe report. Its JSON keys are a contract (issue 2): `mass`,
/// `inertia`, `inertia_point_mass`, `effectiveness`, `hover_thrust`,
/// `thrust_to_weight`, `rank`, `box`; the others are extras.
#[derive(Clone, Debug, Serialize)]
pub struct AirframeReport {
    /// Airframe name.
    pub name: String,
    /// Number of rotors.
    pub rotors: usize,
    /// Mass, kg.
    pub mass: f64,
    /// Inertia of the high-fidelity plant, kg·m², 3×3 rows.
    pub inertia: [[f64; 3]; 3],
    /// Whether `inertia` was given in the file (else it is the point-mass model).
    pub inertia_given: bool,
    /// Point-mass inertia of the low-fidelity plant, kg·m², 3×3 rows.
    pub inertia_point_mass: [[f64; 3]; 3],
    /// F, 6×n, rows Fx Fy Fz τx τy τz.
    pub effectiveness: Vec<Vec<f64>>,
    /// Per-rotor hover thrust, N.
    pub hover_thrust: Vec<f64>,
    /// Largest body-z force over weight.
    pub thrust_to_weight: f64,
    /// Rank of F.
    pub rank: usize,
    /// Rank of the torque rows of F.
    pub torque_rank: usize,
    /// Least rotor headroom at hover, fraction of its range.
    pub hover_margin: f64,
    /// Tilt of the hover attitude from level, rad.
    pub hover_tilt: f64,
    /// The PCA box.
    #[serde(rename = "box")]
    pub wrench_box: WrenchBox,
    /// Box volume over admissible-set volume in the active dimensions (≥ 1).
    pub box_volume_ratio: f64,
    /// Number of vertices of the admissible set.
    pub hull_vertices: usize,
    /// True when no problem was found.
    pub flyable: bool,
    /// Problems that make the airframe unflyable.
    pub problems: Vec<String>,
}

impl AirframeReport {
    /// Builds the report.
    pub fn of(airframe: &Airframe) -> Result<Self, AllocationError> {
        let problem = AllocationProblem::from_airframe(airframe);
        let fly = Flyability::of(airframe)?;
        let set = crate::allocation::WrenchSet::of(&problem)?;
        let wrench_box = WrenchBox::from_vertices(&set.vertices);
        let hull = wrench_box.hull_volume(&problem);
        let f = problem.effectiveness();
        let rows3 = |m: &nalgebra::Matrix3<f64>| [0, 1, 2].map(|r| [0, 1, 2].map(|c| m[(r, c)]));
        Ok(AirframeReport {
            name: airframe.name.clone(),
            rotors: airframe.rotor_count(),
            mass: airframe.mass,
            inertia: rows3(&airframe.inertia),
            inertia_given: airframe.inertia_given,
            inertia_point_mass: rows3(&airframe.inertia_point_mass),
            effectiveness: Axis::ALL
                .iter()
                .map(|a| f.row(a.index()).iter().copied().collect())
                .collect(),
            hover_thrust: fly.hover_thrust.clone(),
            thrust_to_weight: fly.thrust_to_weight,
            rank: fly.rank,
            torque_rank: fly.torque_rank,
            hover_margin: fly.hover_margin,
            hover_tilt: fly.hover_tilt,
            box_volume_ratio: if hull > 0.0 {
                wrench_box.volume() / hull
            } else {
                f64::INFINITY
            },
            hull_vertices: set.vertices.len(),
            wrench_box,
            flyable: fly.is_flyable(),
            problems: fly.problems,
        })
    }

    /// Human-readable table.
    pub fn to_text(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(s, "airframe      {} ({} rotors)", self.name, self.rotors);
        let _ = writeln!(s, "mass          {:.4} kg", self.mass);
        let src = if self.inertia_given {
            "given"
        } else {
            "point-mass model"
        };
        let _ = writeln!(s, "inertia       ({src}) kg·m²");
        for r in &self.inertia {
            let _ = writeln!(
                s,
                "              {:>11.4e} {:>11.4e} {:>11.4e}",
                r[0], r[1], r[2]
            );
        }
        let _ = writeln!(s, "inertia (point-mass model, low fidelity) kg·m²");
        for r in &self.inertia_point_mass {
            let _ = writeln!(
                s,
                "              {:>11.4e} {:>11.4e} {:>11.4e}",
                r[0], r[1], r[2]
            );
        }
        let _ = writeln!(
            s,
            "effectiveness F (wrench per newton of thrust; columns = rotors)"
        );
        for (axis, row) in Axis::ALL.iter().zip(&self.effectiveness) {
            let cells: Vec<String> = row.iter().map(|v| format!("{v:>9.5}")).collect();
            let _ = writeln!(
                s,
                "  {:<3} {}  [{}/N]",
                axis.name(),
                cells.join(" "),
                axis.unit()
            );
        }
        let hover: Vec<String> = self
            .hover_thrust
            .iter()
            .map(|v| format!("{v:.4}"))
            .collect();
        let _ = writeln!(s, "hover thrust  [{}] N", hover.join(", "));
        let _ = writeln!(
            s,
            "hover margin  {:.1} % of thrust range; hover tilt {:.2}°",
            100.0 * self.hover_margin,
            self.hover_tilt.to_degrees()
        );
        let _ = writeln!(s, "thrust/weight {:.3}", self.thrust_to_weight);
        let _ = writeln!(
            s,
            "rank          {} (torque rows: {})",
            self.rank, self.torque_rank
        );
        let _ = writeln!(
            s,
            "box           {} active axes, {} hull vertices, box/hull volume {:.3}",
            self.wrench_box.dimension(),
            self.hull_vertices,
            self.box_volume_ratio
        );
        let scale: Vec<String> = self
            .wrench_box
            .scale
            .iter()
            .map(|v| format!("{v:>7.3}"))
            .collect();
        let _ = writeln!(
            s,
            "  scale (half-range per body axis, N / N·m): {}",
            scale.join(" ")
        );
        let _ = writeln!(
            s,
            "  axis  half-width  center    direction in scaled units (Fx Fy Fz Tx Ty Tz)"
        );
        for k in 0..6 {
            let dir: Vec<String> = self.wrench_box.axes[k]
                .iter()
                .map(|v| format!("{v:>7.3}"))
                .collect();
            let _ = writeln!(
                s,
                "  P{:<3} {:>10.5}  {:>8.5}  {}",
                crate::wrench::Axis::ALL[k].name(),
                self.wrench_box.half_width[k],
                self.wrench_box.center[k],
                dir.join(" ")
            );
        }
        let _ = writeln!(
            s,
            "verdict       {}",
            if self.flyable {
                "flyable".to_string()
            } else {
                self.problems.join("; ")
            }
        );
        s
    }
}
