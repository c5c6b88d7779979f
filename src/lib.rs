//! wrenchpilot: physics-aware neural flight control for multirotors of any
//! rotor layout.
//!
//! Modules follow the data flow of DESIGN.md §1; each depends only on those
//! before it: [`airframe`] → [`allocation`] → [`policy`].

pub mod airframe;
pub mod allocation;
pub mod arg_range;
pub mod check;
pub mod daemon;
pub mod exact_array;
pub mod files;
pub mod link;
pub mod policy;
pub mod wrench;

pub use airframe::{Airframe, AirframeError, Rotor, Spin};
pub use wrench::{Axis, Wrench};

/// `println!` for the binaries that returns an error (a closed pipe, a full
/// disk) through `?` instead of panicking: `check | head` and stdout on
/// `/dev/full` end with a message and exit status 1, not a panic.
#[macro_export]
macro_rules! outln {
    ($($arg:tt)*) => {{
        use ::std::io::Write as _;
        writeln!(::std::io::stdout().lock(), $($arg)*).map_err(|e| {
            ::std::io::Error::new(e.kind(), format!("writing to stdout: {e}"))
        })?
    }};
}
