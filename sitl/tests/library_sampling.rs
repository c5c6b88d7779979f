//! The library's airframe sampler (issue #13 §1): every bound respected,
//! reproducible, rejections counted, every sample a file `check` accepts.

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use rand::SeedableRng;
use rand::rngs::StdRng;
use wrenchpilot::Airframe;
use wrenchpilot::allocation::Flyability;
use wrenchpilot_sitl::library::{
    Sampler, SamplingConfig, SamplingError, airframe_toml, in_ball, on_cap,
};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn config() -> SamplingConfig {
    SamplingConfig::load(&root().join("params/sampling.toml"), &root()).unwrap()
}

#[test]
fn samples_respect_every_bound_and_load_as_flyable_airframes() {
    let c = config();
    for family in ["quad", "hex"] {
        let s = Sampler::new(&c, family).unwrap();
        let set = s.sample(5, 2, 1).unwrap();
        assert_eq!(set.samples.len(), 15, "{family}");
        let nominal = s.nominal();
        for sample in &set.samples {
            let text = airframe_toml(&sample.params, "");
            let af = Airframe::from_toml_str(&text, Path::new("sample.toml"))
                .unwrap_or_else(|e| panic!("{family}: {e}"));
            assert!(Flyability::of(&af).unwrap().is_flyable(), "{}", af.name);
            assert_eq!(af.mass, nominal.mass);
            assert_eq!(af.rotor_count(), nominal.rotor_count());
            for (i, (r, n)) in af.rotors.iter().zip(&nominal.rotors).enumerate() {
                assert_eq!(r.spin, n.spin, "{} rotor {i}", af.name);
                assert_eq!(r.thrust_max, n.thrust_max);
                let arm = s.arm_direction(i);
                let l = r.position.norm();
                assert!(
                    (c.arm_min_m - 1e-9..=c.arm_max_m + 1e-9).contains(&l),
                    "{} rotor {i}: arm {l} m",
                    af.name
                );
                let cone = (r.position.dot(&arm) / l)
                    .clamp(-1.0, 1.0)
                    .acos()
                    .to_degrees();
                assert!(
                    cone <= c.cone_half_angle_deg + 1e-6,
                    "{} rotor {i}: {cone}°",
                    af.name
                );
                let tilt = r.axis.z.clamp(-1.0, 1.0).acos().to_degrees();
                assert!(
                    tilt <= c.axis_tilt_max_deg + 1e-6,
                    "{} rotor {i}: tilt {tilt}°",
                    af.name
                );
            }
            for a in 0..af.rotors.len() {
                for b in a + 1..af.rotors.len() {
                    let d = (af.rotors[a].position - af.rotors[b].position).norm();
                    assert!(
                        d >= c.min_rotor_separation_m,
                        "{}: rotors {a}, {b} {d} m apart",
                        af.name
                    );
                }
            }
        }
        // Neighbours stay within 5° and 5 cm of their base, rotor by rotor.
        for pair in set.samples.windows(2) {
            let (base, n) = (&pair[0], &pair[1]);
            if base.neighbour.is_some() || n.neighbour.is_none() {
                continue;
            }
            for (rb, rn) in base.params.rotor.iter().zip(&n.params.rotor) {
                let dp = (Vector3::from(rb.position) - Vector3::from(rn.position)).norm();
                let da = Vector3::from(rb.axis)
                    .angle(&Vector3::from(rn.axis))
                    .to_degrees();
                assert!(
                    dp <= c.neighbour_position_m + 1e-9,
                    "{}: moved {dp} m",
                    n.params.name
                );
                assert!(
                    da <= c.neighbour_axis_deg + 1e-6,
                    "{}: turned {da}°",
                    n.params.name
                );
            }
        }
    }
}

#[test]
fn sampling_is_reproducible_and_stable_under_a_larger_count() {
    let c = config();
    let s = Sampler::new(&c, "quad").unwrap();
    let text = |set: &wrenchpilot_sitl::library::SampleSet| -> Vec<String> {
        set.samples
            .iter()
            .map(|x| airframe_toml(&x.params, ""))
            .collect()
    };
    let a = text(&s.sample(3, 1, 7).unwrap());
    let b = text(&s.sample(3, 1, 7).unwrap());
    assert_eq!(a, b);
    let more = text(&s.sample(4, 1, 7).unwrap());
    assert_eq!(a[..], more[..a.len()]);
    let other = text(&s.sample(3, 1, 8).unwrap());
    assert_ne!(a, other);
}

#[test]
fn tight_checks_reject_and_count_and_impossible_ones_give_up_with_the_reasons() {
    let mut c = config();
    c.min_hover_margin = 0.4;
    let set = Sampler::new(&c, "quad").unwrap().sample(3, 0, 1).unwrap();
    assert!(
        set.rejected.get("hover_margin").copied().unwrap_or(0) > 0,
        "{:?}",
        set.rejected
    );
    c.min_tilt_torque_nm = 50.0;
    c.max_attempts = 20;
    match Sampler::new(&c, "quad").unwrap().sample(1, 0, 1) {
        Err(SamplingError::Exhausted {
            rejections,
            attempts,
            ..
        }) => {
            assert_eq!(attempts, 20);
            assert_eq!(rejections.values().sum::<u64>(), 20, "{rejections:?}");
        }
        other => panic!("{other:?}"),
    }
    assert!(matches!(
        Sampler::new(&c, "octo"),
        Err(SamplingError::UnknownFamily { .. })
    ));
}

/// The draws are uniform: on a cap of half-angle γ, cos θ is uniform on
/// [cos γ, 1] (mean (1 + cos γ)/2) and the azimuth has no preferred side;
/// in a ball of radius R the mean radius is 3R/4. 20 000 seeded draws,
/// tolerances about 5 standard errors.
#[test]
fn cap_and_ball_draws_are_uniform() {
    let mut rng = StdRng::seed_from_u64(3);
    let gamma = 60f64.to_radians();
    let c = Vector3::new(1.0, 1.0, 0.0).normalize();
    let n = 20_000;
    let draws: Vec<Vector3<f64>> = (0..n).map(|_| on_cap(&c, gamma, &mut rng)).collect();
    let mean_cos = draws.iter().map(|d| d.dot(&c)).sum::<f64>() / n as f64;
    let expect = 0.5 * (1.0 + gamma.cos());
    // sd of a uniform on [0.5, 1] is 0.144; se 0.001.
    assert!((mean_cos - expect).abs() < 0.005, "{mean_cos} vs {expect}");
    let side = draws.iter().map(|d| d.z).sum::<f64>() / n as f64;
    assert!(side.abs() < 0.01, "{side}");
    assert!(
        draws
            .iter()
            .all(|d| (d.norm() - 1.0).abs() < 1e-12 && d.dot(&c) >= gamma.cos() - 1e-12)
    );
    let r = 0.05;
    let mean_r = (0..n).map(|_| in_ball(r, &mut rng).norm()).sum::<f64>() / n as f64;
    assert!((mean_r / r - 0.75).abs() < 0.01, "{}", mean_r / r);
}

/// The linear part of a box's command → wrench map, `S R_PSᵀ diag(h)`.
fn command_map(b: &wrenchpilot::allocation::WrenchBox) -> nalgebra::Matrix6<f64> {
    let s = nalgebra::Matrix6::from_diagonal(&nalgebra::Vector6::from(b.scale));
    let h = nalgebra::Matrix6::from_diagonal(&nalgebra::Vector6::from(b.half_width));
    s * b.frame_inverse() * h
}

#[test]
fn sampled_neighbours_read_each_command_as_nearly_the_same_wrench() {
    // A neighbour (axes within 5°, positions within 5 cm) must give box
    // coordinate k nearly the wrench its base gives it, or a policy cannot
    // carry over between them (the library's premise). Measured here as
    // ‖A₁ − A₂‖ / ‖A₁‖ (Frobenius) of the two command → wrench maps. The
    // version-2 box (principal axes matched to body axes) gave 0.22–1.31
    // on these 12 quadrotor pairs and 0.12–1.34 on the 12 hexarotor pairs
    // (as if the commands were unrelated); version 3 gives 0.06–0.14 and
    // 0.08–0.26.
    use wrenchpilot::allocation::{AllocationProblem, WrenchBox};
    let c = config();
    let mut worst: f64 = 0.0;
    for family in ["quad", "hex"] {
        let s = Sampler::new(&c, family).unwrap();
        let set = s.sample(6, 2, 1).unwrap();
        let mut base_map = None;
        for sample in &set.samples {
            let af =
                Airframe::from_toml_str(&airframe_toml(&sample.params, ""), Path::new("s.toml"))
                    .unwrap();
            let b = WrenchBox::of(&AllocationProblem::from_airframe(&af)).unwrap();
            let a = command_map(&b);
            match sample.neighbour {
                None => base_map = Some(a),
                Some(_) => {
                    let a0 = base_map.expect("a base before its neighbours");
                    let d = (a - a0).norm() / a0.norm();
                    eprintln!("{family} {}: {d:.3}", af.name);
                    worst = worst.max(d);
                }
            }
        }
    }
    assert!(worst < 0.3, "worst relative difference {worst:.3}");
}

/// `library sample … --name NAME` through the built binary, into a fresh
/// directory; returns that directory and the command's output.
fn sample_named(tag: &str, args: &[&str]) -> (PathBuf, std::process::Output) {
    let dir = std::env::temp_dir().join(format!(
        "wrenchpilot-sitl-sample-{}-{tag}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_wrenchpilot-sitl"))
        .current_dir(root())
        .args(["library", "sample"])
        .args(args)
        .arg("--out")
        .arg(&dir)
        .output()
        .unwrap();
    (dir, out)
}

#[test]
fn the_table_ii_random_quadrotor_is_rebuilt_byte_for_byte_by_the_command_in_its_header() {
    // hex_random is not sampled yet (README, `library sample`).
    let family = "quad";
    let name = format!("{family}_random");
    let committed =
        std::fs::read_to_string(root().join(format!("params/airframes/{name}.toml"))).unwrap();
    // The header's second line is the command that made the file.
    let command = committed.lines().nth(1).unwrap();
    let expected = format!(
        "# wrenchpilot-sitl library sample --sampling params/sampling.toml --family {family} --count 1 --neighbours 0 --seed 3 --out params/airframes --name {name}"
    );
    assert_eq!(command, expected, "{name}: the recorded command");
    let (dir, out) = sample_named(
        &name,
        &[
            "--family",
            family,
            "--count",
            "1",
            "--neighbours",
            "0",
            "--seed",
            "3",
            "--name",
            &name,
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rebuilt = std::fs::read_to_string(dir.join(format!("{name}.toml"))).unwrap();
    let rebuilt = rebuilt.replace(&dir.display().to_string(), "params/airframes");
    assert_eq!(
        rebuilt, committed,
        "{name}: rebuilt from its header's command"
    );
    // Only the airframe: OUT may be params/airframes itself.
    let files: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
    assert_eq!(files.len(), 1, "{name}: {files:?}");
    // The draws do not depend on the name: the same airframe as base 0
    // of seed 3 under its library name.
    let set = Sampler::new(&config(), family)
        .unwrap()
        .sample(1, 0, 3)
        .unwrap();
    let mut drawn = set.samples[0].params.clone();
    assert_eq!(drawn.name, format!("{family}_s3_000"));
    drawn.name.clone_from(&name);
    let header: String = committed
        .lines()
        .take(3)
        .map(|l| format!("{l}\n"))
        .collect();
    assert_eq!(
        airframe_toml(&drawn, &header),
        committed,
        "{name}: base 0 of seed 3"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_name_is_refused_for_more_than_one_airframe() {
    for extra in [
        ["--count", "2", "--neighbours", "0"],
        ["--count", "1", "--neighbours", "1"],
    ] {
        let mut args = vec!["--family", "quad", "--name", "x"];
        args.extend(extra);
        let (dir, out) = sample_named("refused", &args);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("--name names one airframe"), "{err}");
        assert!(!dir.exists(), "nothing written");
    }
}
