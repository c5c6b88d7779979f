//! Result files a person can look at: PNG plots.

mod plot;

pub use plot::{PlotError, PlotSpec, Series, line_plot, panel_plot};
