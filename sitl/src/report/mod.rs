//! Result files a person can look at: PNG plots.

mod plot;

pub use plot::{PlotError, PlotSpec, Series, grid_plot, line_plot, panel_plot};
