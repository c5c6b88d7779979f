//! Batch labelling: many wrenches → QP-expert thrusts, in parallel (rayon),
//! one solver workspace per chunk reused across its wrenches.

use rayon::prelude::*;

use super::{
    ActiveSetExpert, AllocationError, AllocationProblem, Allocator, MinNormAllocator, QpExpert,
};
use crate::wrench::Wrench;

/// Wrenches per parallel work item; each item clones one solver.
pub const LABEL_CHUNK: usize = 512;

/// Which expert labels the data.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LabelKind {
    /// The bounded expert (constrained allocation nets).
    Bounded,
    /// The unbounded expert (unconstrained allocation nets).
    Unbounded,
}

/// What a labelling run did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LabelReport {
    /// Wrenches labelled.
    pub samples: usize,
    /// Samples the active-set path handed to clarabel.
    pub fallbacks: usize,
    /// Active-set changes summed over all samples.
    pub active_set_changes: usize,
}

/// Labels wrenches with the QP expert of one airframe.
#[derive(Clone, Debug)]
pub struct Labeler {
    problem: AllocationProblem,
    kind: LabelKind,
    bounded: Option<ActiveSetExpert>,
    unbounded: MinNormAllocator,
}

impl Labeler {
    /// Prepares the solvers.
    pub fn new(problem: AllocationProblem, kind: LabelKind) -> Result<Self, AllocationError> {
        let bounded = match kind {
            LabelKind::Bounded => Some(ActiveSetExpert::new(problem.clone())?),
            LabelKind::Unbounded => None,
        };
        let unbounded = MinNormAllocator::new(problem.clone());
        Ok(Labeler {
            problem,
            kind,
            bounded,
            unbounded,
        })
    }

    /// The expert kind.
    pub fn kind(&self) -> LabelKind {
        self.kind
    }

    /// Writes the thrusts (N) of each wrench into `thrusts` (row-major,
    /// `wrenches.len() × n`), using rayon's current thread pool.
    pub fn label(
        &self,
        wrenches: &[Wrench],
        thrusts: &mut [f64],
    ) -> Result<LabelReport, AllocationError> {
        let n = self.problem.rotor_count();
        if thrusts.len() != wrenches.len() * n {
            return Err(AllocationError::Dimension {
                what: "label output",
                expected: wrenches.len() * n,
                found: thrusts.len(),
            });
        }
        let reports: Result<Vec<LabelReport>, AllocationError> = thrusts
            .par_chunks_mut(LABEL_CHUNK * n)
            .zip(wrenches.par_chunks(LABEL_CHUNK))
            .map(|(out, ws)| self.label_chunk(ws, out))
            .collect();
        Ok(reports?
            .into_iter()
            .fold(LabelReport::default(), |acc, r| LabelReport {
                samples: acc.samples + r.samples,
                fallbacks: acc.fallbacks + r.fallbacks,
                active_set_changes: acc.active_set_changes + r.active_set_changes,
            }))
    }

    fn label_chunk(
        &self,
        wrenches: &[Wrench],
        out: &mut [f64],
    ) -> Result<LabelReport, AllocationError> {
        let n = self.problem.rotor_count();
        let mut report = LabelReport {
            samples: wrenches.len(),
            ..LabelReport::default()
        };
        match &self.bounded {
            None => {
                let mut alloc = self.unbounded.clone();
                for (w, u) in wrenches.iter().zip(out.chunks_mut(n)) {
                    alloc.allocate_into(w, u)?;
                }
            }
            Some(proto) => {
                let mut fast = proto.clone();
                let mut reference: Option<QpExpert> = None;
                for (w, u) in wrenches.iter().zip(out.chunks_mut(n)) {
                    match fast.solve_counting(w, u) {
                        Ok(changes) => report.active_set_changes += changes,
                        Err(AllocationError::SolverFailed { .. }) => {
                            report.fallbacks += 1;
                            if reference.is_none() {
                                reference = Some(QpExpert::bounded(self.problem.clone())?);
                            }
                            reference.as_mut().expect("just set").allocate_into(w, u)?;
                        }
                        Err(e) => return Err(e),
                    }
                }
            }
        }
        Ok(report)
    }
}
