//! `wrenchpilot-sitl train-alloc`: sample, label, train, evaluate, and write
//! an allocation net with everything a person or the runtime needs:
//!
//! ```text
//! OUT/{stem}.onnx             the net (input `box_command` [batch×6], output `thrust_normalized` [batch×n])
//! OUT/{stem}.toml             metadata: kind, airframe + SHA-256, ONNX SHA-256, PCA box, accuracy, provenance
//! OUT/{stem}_accuracy.toml    error vs the QP expert on fresh samples (paper Table II measure)
//! OUT/{stem}_curve.csv/.png   learning curve (Adam runs)
//! OUT/checkpoints/{stem}.*    the net and its Adam state (safetensors + TOML)
//! ```
//! with `stem` = `allocation` (unconstrained) or `allocation_constrained`.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;
use wrenchpilot::Airframe;
use wrenchpilot::allocation::{AllocationProblem, LabelKind, WrenchBox};
use wrenchpilot::policy::{
    ALLOCATION_INPUT, ALLOCATION_META_VERSION, ALLOCATION_OUTPUT, AllocationKind, AllocationMeta,
    AllocationTraining, MeasuredAccuracy, sha256_file, sha256_hex,
};

use super::{
    Accuracy, AffineFit, EpochRecord, SupervisedConfig, adam_for, constrained_shape, predict,
    sample_dataset, train_supervised, unconstrained_shape,
};
use crate::nn::{Mlp, checkpoint};
use crate::onnx::ExportSpec;
use crate::report::{PlotSpec, Series, line_plot};

/// How the unconstrained net is fitted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinearFit {
    /// Exact least squares written into the two linear layers.
    LeastSquares,
    /// Adam on the MSE, like the constrained net (the paper's way).
    Adam,
}

/// Options of one training run.
#[derive(Clone, Debug)]
pub struct TrainAllocOptions {
    /// The airframe file.
    pub airframe: PathBuf,
    /// Constrained (bounded expert, 3×100 LeakyReLU) or unconstrained.
    pub constrained: bool,
    /// Labelled training samples.
    pub samples: usize,
    /// Fresh samples for the final accuracy (Table II uses 1e5).
    pub eval_samples: usize,
    /// Seed of sampling, initialisation and shuffling.
    pub seed: u64,
    /// How to fit the unconstrained net.
    pub linear_fit: LinearFit,
    /// Adam hyper-parameters (epochs, batch, learning rates; its seed is
    /// replaced by `seed`).
    pub supervised: SupervisedConfig,
    /// Output directory.
    pub out: PathBuf,
}

impl TrainAllocOptions {
    /// Defaults for a kind: unconstrained 20 000 samples fitted exactly;
    /// constrained 1 000 000 samples, 40 epochs of Adam.
    pub fn defaults(airframe: PathBuf, constrained: bool, out: PathBuf) -> Self {
        TrainAllocOptions {
            airframe,
            constrained,
            samples: if constrained { 1_000_000 } else { 20_000 },
            eval_samples: 100_000,
            seed: 0,
            linear_fit: LinearFit::LeastSquares,
            supervised: SupervisedConfig {
                epochs: if constrained { 40 } else { 30 },
                batch: 1024,
                lr: 3e-3,
                lr_final: 1e-5,
                seed: 0,
            },
            out,
        }
    }
}

/// What a run produced.
#[derive(Clone, Debug, Serialize)]
pub struct TrainAllocOutcome {
    /// Kind of net.
    pub kind: String,
    /// Accuracy on the fresh evaluation samples.
    pub accuracy: Accuracy,
    /// Wall time of labelling, s.
    pub label_s: f64,
    /// Wall time of training, s.
    pub train_s: f64,
    /// Written ONNX file.
    pub onnx: PathBuf,
    /// Written metadata file.
    pub meta: PathBuf,
}

/// Why a run failed: the step and the underlying error's message.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{step}: {message}")]
pub struct PipelineError {
    /// The step that failed (`labelling`, `ONNX export`, …).
    pub step: &'static str,
    /// What went wrong.
    pub message: String,
}

fn step<T, E: std::fmt::Display>(what: &'static str, r: Result<T, E>) -> Result<T, PipelineError> {
    r.map_err(|e| PipelineError {
        step: what,
        message: e.to_string(),
    })
}

/// Runs the whole pipeline; `log` receives one line per event (labelling
/// done, each epoch, files written) for the progress display.
pub fn train_allocation(
    opts: &TrainAllocOptions,
    mut log: impl FnMut(&str),
    mut on_epoch: impl FnMut(&EpochRecord),
) -> Result<TrainAllocOutcome, PipelineError> {
    let airframe = step("airframe", Airframe::load(&opts.airframe))?;
    let problem = AllocationProblem::from_airframe(&airframe);
    let wrench_box = step("PCA box", WrenchBox::of(&problem))?;
    let n = problem.rotor_count();
    let (kind, label_kind) = if opts.constrained {
        (AllocationKind::Constrained, LabelKind::Bounded)
    } else {
        (AllocationKind::Unconstrained, LabelKind::Unbounded)
    };
    step("output directory", std::fs::create_dir_all(&opts.out))?;

    let t0 = Instant::now();
    let train = step(
        "labelling",
        sample_dataset(&problem, &wrench_box, label_kind, opts.samples, opts.seed),
    )?;
    let validation = step(
        "labelling",
        sample_dataset(
            &problem,
            &wrench_box,
            label_kind,
            10_000.min(opts.eval_samples.max(1)),
            opts.seed ^ 0x5EED_0001,
        ),
    )?;
    let eval = step(
        "labelling",
        sample_dataset(
            &problem,
            &wrench_box,
            label_kind,
            opts.eval_samples,
            opts.seed ^ 0x5EED_0002,
        ),
    )?;
    let label_s = t0.elapsed().as_secs_f64();
    log(&format!(
        "labelled {} + {} + {} samples in {label_s:.1} s ({} QP fallbacks)",
        train.len(),
        validation.len(),
        eval.len(),
        train.report.fallbacks
    ));

    let t1 = Instant::now();
    let shape = if opts.constrained {
        constrained_shape(n)
    } else {
        unconstrained_shape(n)
    };
    let mut mlp: Mlp<f32> = Mlp::new(shape, opts.seed);
    let mut adam = adam_for(&mlp, opts.supervised.lr);
    let mut curve = Vec::new();
    let method = if !opts.constrained && opts.linear_fit == LinearFit::LeastSquares {
        let fit = step("least-squares fit", AffineFit::fit(&train))?;
        let layers = step("least-squares fit", fit.to_two_layers(32, opts.seed))?;
        let mut params = Vec::with_capacity(mlp.param_count());
        for l in layers {
            params.extend(l.weight);
            params.extend(l.bias);
        }
        mlp = step(
            "least-squares fit",
            Mlp::from_params(mlp.shape().clone(), params),
        )?;
        "least-squares"
    } else {
        let config = SupervisedConfig {
            seed: opts.seed,
            ..opts.supervised
        };
        curve = train_supervised(
            &mut mlp,
            &mut adam,
            &train,
            &validation,
            &config,
            &mut on_epoch,
        );
        "adam"
    };
    let train_s = t1.elapsed().as_secs_f64();
    let accuracy = Accuracy::measure(&predict(&mlp, &eval), &eval.targets_f64, n);
    log(&format!(
        "{kind} net ({method}): max |e| {:.2e}, mean |e| {:.2e} over {} fresh samples; trained in {train_s:.1} s",
        accuracy.max_abs, accuracy.mean_abs, accuracy.samples
    ));

    let stem = kind.stem();
    let onnx_path = opts.out.join(format!("{stem}.onnx"));
    let spec = ExportSpec::new(ALLOCATION_INPUT, ALLOCATION_OUTPUT, crate::onnx::layers_of(&mlp))
        .with_doc(format!("wrenchpilot {kind} allocation net for `{}`: PCA-box coordinates → thrusts normalized to [thrust_min, thrust_max]", airframe.name))
        .with_metadata("kind", kind.name())
        .with_metadata("airframe", airframe.name.clone());
    let bytes = step("ONNX export", crate::onnx::to_bytes(&spec))?;
    step("ONNX export", std::fs::write(&onnx_path, &bytes))?;
    let meta = AllocationMeta {
        format_version: ALLOCATION_META_VERSION,
        kind,
        airframe: airframe.name.clone(),
        airframe_sha256: step("airframe checksum", sha256_file(&opts.airframe))?,
        onnx: format!("{stem}.onnx"),
        onnx_sha256: sha256_hex(&bytes),
        rotors: n,
        box_version: wrenchpilot::allocation::BOX_VERSION,
        wrench_box,
        accuracy: MeasuredAccuracy {
            max_abs: accuracy.max_abs,
            mean_abs: accuracy.mean_abs,
            samples: accuracy.samples,
        },
        training: AllocationTraining {
            method: method.into(),
            samples: train.len(),
            epochs: curve.len(),
            seed: opts.seed,
            wall_s: label_s + train_s,
            created_by: concat!("wrenchpilot-sitl ", env!("CARGO_PKG_VERSION")).into(),
        },
    };
    let meta_path = AllocationMeta::path(&opts.out, kind);
    step("metadata", meta.save(&meta_path))?;
    let acc_path = opts.out.join(format!("{stem}_accuracy.toml"));
    step(
        "accuracy report",
        std::fs::write(&acc_path, accuracy_report(&airframe.name, kind, &accuracy)),
    )?;
    let mut ck_meta = checkpoint::CheckpointMeta::new(opts.seed);
    ck_meta.step = adam.step_count();
    ck_meta
        .provenance
        .insert("airframe".into(), airframe.name.clone().into());
    ck_meta.provenance.insert("kind".into(), kind.name().into());
    ck_meta.provenance.insert("method".into(), method.into());
    step(
        "checkpoint",
        checkpoint::save(
            &opts.out.join("checkpoints"),
            stem,
            &mlp,
            (method == "adam").then_some(&adam),
            &ck_meta,
        ),
    )?;
    if !curve.is_empty() {
        step(
            "learning curve",
            write_curve(&opts.out, stem, &airframe.name, kind, &curve),
        )?;
    }
    log(&format!(
        "wrote {} and {}",
        onnx_path.display(),
        meta_path.display()
    ));
    Ok(TrainAllocOutcome {
        kind: kind.name().into(),
        accuracy,
        label_s,
        train_s,
        onnx: onnx_path,
        meta: meta_path,
    })
}

fn accuracy_report(airframe: &str, kind: AllocationKind, a: &Accuracy) -> String {
    let paper = super::TABLE_II_AIRFRAMES
        .iter()
        .position(|n| *n == airframe)
        .map(|row| {
            let (name, c, u) = super::PAPER_TABLE_II[row];
            let (max, mean) = if kind == AllocationKind::Constrained {
                c
            } else {
                u
            };
            format!("\n[paper]\nrow = \"{name}\"\nmax_abs = {max:e}\nmean_abs = {mean:e}\n")
        });
    format!(
        "# Error of the {kind} allocation net against the QP expert, thrusts normalized to the thrust range,\n# over fresh samples uniform in the PCA box (paper Table II measure).\nairframe = \"{airframe}\"\nkind = \"{kind}\"\nsamples = {}\nmax_abs = {:e}\nmean_abs = {:e}\nrms = {:e}\n{}",
        a.samples,
        a.max_abs,
        a.mean_abs,
        a.rms,
        paper.unwrap_or_default()
    )
}

fn write_curve(
    dir: &Path,
    stem: &str,
    airframe: &str,
    kind: AllocationKind,
    curve: &[EpochRecord],
) -> Result<(), String> {
    let csv = dir.join(format!("{stem}_curve.csv"));
    let mut f = std::fs::File::create(&csv).map_err(|e| format!("{}: {e}", csv.display()))?;
    let mut text = String::from("epoch,train_mse,val_max_abs,val_mean_abs,lr,elapsed_s\n");
    for r in curve {
        text += &format!(
            "{},{:e},{:e},{:e},{:e},{:.3}\n",
            r.epoch, r.train_mse, r.validation.max_abs, r.validation.mean_abs, r.lr, r.elapsed_s
        );
    }
    f.write_all(text.as_bytes())
        .map_err(|e| format!("{}: {e}", csv.display()))?;
    let mse: Vec<(f64, f64)> = curve
        .iter()
        .map(|r| (r.epoch as f64, r.train_mse))
        .collect();
    let mean: Vec<(f64, f64)> = curve
        .iter()
        .map(|r| (r.epoch as f64, r.validation.mean_abs))
        .collect();
    let max: Vec<(f64, f64)> = curve
        .iter()
        .map(|r| (r.epoch as f64, r.validation.max_abs))
        .collect();
    let title = format!("{airframe}: {kind} allocation net");
    let spec = PlotSpec {
        title: &title,
        x_label: "epoch",
        y_label: "error (normalized thrust)",
        log_y: true,
    };
    line_plot(
        &dir.join(format!("{stem}_curve.png")),
        &spec,
        &[
            Series {
                label: "train MSE",
                points: &mse,
            },
            Series {
                label: "validation mean |e|",
                points: &mean,
            },
            Series {
                label: "validation max |e|",
                points: &max,
            },
        ],
    )
    .map_err(|e| e.to_string())
}
