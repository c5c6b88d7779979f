//! The policy library (paper §III-C, §IV-A, Algorithm 1): sampled
//! airframes, trained once each, from which a new airframe's training is
//! initialized. So far: the airframe sampler.

mod sampling;

pub use sampling::{
    FamilyConfig, Sample, SampleSet, Sampler, SamplingConfig, SamplingError, airframe_toml,
    in_ball, on_cap,
};
