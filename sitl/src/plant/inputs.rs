//! What `simulate` reads from its user: the thrust sequence (CSV) and the
//! initial condition (`--initial`, JSON), each checked cell by cell with
//! errors that name the file, line, column or key.

use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use serde_json::Value;

use super::VehicleState;

/// Reads the thrust rows: `n` finite numbers per row. A first data line
/// with no numeric cell is a header; `#` starts a comment; blank lines are
/// skipped.
pub fn read_thrusts_csv(path: &Path, n: usize, airframe: &str) -> Result<Vec<Vec<f64>>> {
    let text = wrenchpilot::files::read_bounded_string(path, wrenchpilot::files::TABLE_FILE_LIMIT)
        .with_context(|| format!("cannot read thrusts CSV {}", path.display()))?;
    parse_thrusts_csv(&text, path, n, airframe)
}

/// [`read_thrusts_csv`] on text already read (`path` names it in errors).
pub fn parse_thrusts_csv(
    text: &str,
    path: &Path,
    n: usize,
    airframe: &str,
) -> Result<Vec<Vec<f64>>> {
    let file = path.display();
    let mut rows = Vec::new();
    let mut first = true;
    for (k, raw) in text.lines().enumerate() {
        let line_no = k + 1;
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let cells: Vec<&str> = line.split(',').map(str::trim).collect();
        if first {
            first = false;
            if cells.iter().all(|c| c.parse::<f64>().is_err()) {
                continue; // header
            }
        }
        if cells.len() != n {
            bail!(
                "{file}: line {line_no}: expected {n} columns (one per rotor of {airframe}), found {}",
                cells.len()
            );
        }
        let mut row = Vec::with_capacity(n);
        for (c, cell) in cells.iter().enumerate() {
            let value: f64 = cell.parse().map_err(|_| {
                anyhow!(
                    "{file}: line {line_no}, column {}: `{cell}` is not a number",
                    c + 1
                )
            })?;
            if !value.is_finite() {
                bail!(
                    "{file}: line {line_no}, column {}: `{cell}` is not a finite number",
                    c + 1
                );
            }
            row.push(value);
        }
        rows.push(row);
    }
    if rows.is_empty() {
        bail!("{file}: no thrust rows");
    }
    Ok(rows)
}

/// An initial condition of `simulate`.
#[derive(Debug, Default)]
pub struct Initial {
    /// Start time, s.
    pub t: f64,
    /// The state.
    pub state: VehicleState,
    /// Rotor thrusts, N (default: the plant's own start).
    pub rotor_thrusts: Option<Vec<f64>>,
}

const INITIAL_KEYS: &str = "t, position, velocity, quaternion, body_rates, rotor_thrusts";

/// Parses `--initial`: inline JSON when it starts with `{`, else a file path.
pub fn parse_initial(spec: &str, rotors: usize) -> Result<Initial> {
    let text = if spec.trim_start().starts_with('{') {
        spec.to_string()
    } else {
        wrenchpilot::files::read_bounded_string(
            std::path::Path::new(spec),
            wrenchpilot::files::TEXT_FILE_LIMIT,
        )
        .with_context(|| format!("--initial: cannot read {spec}"))?
    };
    parse_initial_json(&text, rotors)
}

/// The JSON object of `--initial`.
pub fn parse_initial_json(text: &str, rotors: usize) -> Result<Initial> {
    let value: Value =
        serde_json::from_str(text).map_err(|e| anyhow!("--initial: invalid JSON: {e}"))?;
    let object = value
        .as_object()
        .ok_or_else(|| anyhow!("--initial: expected a JSON object with keys {INITIAL_KEYS}"))?;
    let mut init = Initial::default();
    for (key, v) in object {
        match key.as_str() {
            "t" => init.t = numbers(key, v, 1)?[0],
            "position" => init.state.position = Vector3::from_column_slice(&numbers(key, v, 3)?),
            "velocity" => init.state.velocity = Vector3::from_column_slice(&numbers(key, v, 3)?),
            "body_rates" => {
                init.state.body_rates = Vector3::from_column_slice(&numbers(key, v, 3)?)
            }
            "quaternion" => {
                let q = numbers(key, v, 4)?;
                let q = Quaternion::new(q[0], q[1], q[2], q[3]);
                if (q.norm() - 1.0).abs() > 1e-3 {
                    bail!(
                        "--initial: key `quaternion`: norm {} is not 1 (w, x, y, z, unit)",
                        q.norm()
                    );
                }
                init.state.attitude = UnitQuaternion::from_quaternion(q);
            }
            "rotor_thrusts" => init.rotor_thrusts = Some(numbers(key, v, rotors)?),
            other => bail!("--initial: unknown key `{other}` (expected {INITIAL_KEYS})"),
        }
    }
    Ok(init)
}

/// `len` finite numbers from a JSON number (len 1) or array.
fn numbers(key: &str, v: &Value, len: usize) -> Result<Vec<f64>> {
    let what = if len == 1 {
        "a finite number".to_string()
    } else {
        format!("an array of {len} finite numbers")
    };
    let bad = || anyhow!("--initial: key `{key}`: expected {what}, found {v}");
    let items: Vec<&Value> = match v {
        Value::Array(a) if len > 1 || a.len() == 1 => a.iter().collect(),
        Value::Number(_) if len == 1 => vec![v],
        _ => return Err(bad()),
    };
    if items.len() != len {
        return Err(bad());
    }
    items
        .iter()
        .map(|x| x.as_f64().filter(|f| f.is_finite()).ok_or_else(bad))
        .collect()
}
