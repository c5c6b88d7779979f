//! Training: supervised allocation nets from the QP expert.

pub mod alloc;
pub mod ppo;
