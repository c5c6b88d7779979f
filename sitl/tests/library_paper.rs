//! `wrenchpilot-sitl library paper --quick` end to end (issue #13: the
//! quick library pipeline): a library built from scratch, the savings
//! experiment and the correlation on it, every output file with its
//! columns. It trains for several minutes even in release, so it is a
//! benchmark, not part of the test command:
//! `cargo test --release -p wrenchpilot-sitl --test library_paper -- --ignored`.

use std::path::Path;
use std::process::Command;

fn rows(path: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

#[test]
#[ignore = "trains for minutes: run with --release -- --ignored"]
fn the_quick_paper_run_writes_every_result() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = std::env::temp_dir().join(format!("wp-paper-{}", std::process::id()));
    let status = Command::new(env!("CARGO_BIN_EXE_wrenchpilot-sitl"))
        .current_dir(&root)
        .args(["library", "paper", "--quick", "--out"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success(), "library paper --quick failed");
    // The library: three entries per family, in its index.
    let index = std::fs::read_to_string(out.join("library/library.toml")).unwrap();
    for name in [
        "quad_s1_000",
        "quad_s1_000_n0",
        "quad_s1_000_n1",
        "hex_s1_000",
        "hex_s1_000_n0",
        "hex_s1_000_n1",
    ] {
        assert!(index.contains(name), "{name} missing from the index");
    }
    // Savings: rows for both rotor counts, fractions below 1 (a variant
    // whose entries were all discarded is skipped, not fatal).
    let savings = rows(&out.join("savings.csv"));
    assert_eq!(
        savings[0],
        [
            "rotors",
            "variant",
            "savings_median",
            "savings_p25",
            "savings_p75"
        ]
    );
    for rotors in ["4", "6"] {
        assert!(
            savings.iter().any(|r| r[0] == rotors),
            "no savings row for {rotors} rotors"
        );
    }
    for row in &savings[1..] {
        let s: f64 = row[2].parse().unwrap();
        assert!(s.is_finite() && s < 1.0, "{row:?}");
    }
    assert!(out.join("savings.png").is_file());
    // Correlation: every measure for each rotor count that has pairs.
    let corr = rows(&out.join("correlation.csv"));
    assert_eq!(
        corr[0][..5],
        ["measure", "rotors", "goal", "abs_rho", "p_value"]
    );
    for measure in ["c", "wd", "r"] {
        assert!(
            corr.iter().any(|r| r[0] == measure),
            "no correlation row for m_{measure}"
        );
    }
    assert!(out.join("pairs.csv").is_file());
    std::fs::remove_dir_all(&out).ok();
}
