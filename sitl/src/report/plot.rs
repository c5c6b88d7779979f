//! PNG line plots (plotters, bitmap backend) of learning curves and other
//! per-step series. Text is rendered with the DejaVu Sans font embedded in
//! the binary, so plots work on a machine without system fonts.

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;
use plotters::style::FontStyle;

/// Font family name under which DejaVu Sans is registered.
const FONT: &str = "dejavu-sans";

/// Why a plot could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Nothing to plot.
    #[error("{file}: no finite points to plot")]
    Empty {
        /// The PNG path.
        file: String,
    },
    /// The backend failed (I/O, encoding).
    #[error("{file}: cannot draw plot: {message}")]
    Backend {
        /// The PNG path.
        file: String,
        /// The backend's message.
        message: String,
    },
}

/// One named series of `(x, y)` points.
#[derive(Clone, Debug)]
pub struct Series<'a> {
    /// Legend label.
    pub label: &'a str,
    /// Points; non-finite ones are skipped.
    pub points: &'a [(f64, f64)],
}

/// Axis labels, title and scale of a plot.
#[derive(Clone, Debug)]
pub struct PlotSpec<'a> {
    /// Title above the plot.
    pub title: &'a str,
    /// Label of the x axis.
    pub x_label: &'a str,
    /// Label of the y axis.
    pub y_label: &'a str,
    /// Logarithmic y axis (non-positive values are skipped).
    pub log_y: bool,
}

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bytes are a valid TrueType file shipped by the `dejavu` crate.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
    });
}

/// Draws the series into a 900×540 PNG at `path`.
pub fn line_plot(path: &Path, spec: &PlotSpec<'_>, series: &[Series<'_>]) -> Result<(), PlotError> {
    panel_plot(path, (900, 540), &[(spec.clone(), series.to_vec())])
}

/// Draws several plots side by side into one PNG of `size` pixels.
pub fn panel_plot(
    path: &Path,
    size: (u32, u32),
    panels: &[(PlotSpec<'_>, Vec<Series<'_>>)],
) -> Result<(), PlotError> {
    grid_plot(path, size, panels.len().max(1), panels)
}

/// Draws several plots into one PNG of `size` pixels, `columns` to a row
/// (row by row).
pub fn grid_plot(
    path: &Path,
    size: (u32, u32),
    columns: usize,
    panels: &[(PlotSpec<'_>, Vec<Series<'_>>)],
) -> Result<(), PlotError> {
    register_font();
    let file = path.display().to_string();
    let backend_err = |e: &dyn std::fmt::Display| PlotError::Backend {
        file: file.clone(),
        message: e.to_string(),
    };
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| backend_err(&e))?;
    let columns = columns.clamp(1, panels.len().max(1));
    let rows = panels.len().div_ceil(columns).max(1);
    let areas = root.split_evenly((rows, columns));
    for (area, (spec, series)) in areas.iter().zip(panels) {
        draw_panel(area, spec, series, &file)?;
    }
    root.present().map_err(|e| backend_err(&e))?;
    Ok(())
}

fn draw_panel(
    root: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    spec: &PlotSpec<'_>,
    series: &[Series<'_>],
    file: &str,
) -> Result<(), PlotError> {
    let file = file.to_string();
    let keep = |&(x, y): &(f64, f64)| x.is_finite() && y.is_finite() && (!spec.log_y || y > 0.0);
    let all: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|s| s.points.iter().copied().filter(keep))
        .collect();
    if all.is_empty() {
        return Err(PlotError::Empty { file });
    }
    let (mut x0, mut x1) = all
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.0), b.max(p.0))
        });
    let (mut y0, mut y1) = all
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.1), b.max(p.1))
        });
    if x1 <= x0 {
        x1 = x0 + 1.0;
        x0 -= 1.0;
    }
    if y1 <= y0 {
        let pad = if y0 == 0.0 { 1.0 } else { y0.abs() * 0.1 };
        y0 -= pad;
        y1 += pad;
    }
    let backend_err = |e: &dyn std::fmt::Display| PlotError::Backend {
        file: file.clone(),
        message: e.to_string(),
    };
    let colors = [BLUE, RED, GREEN, MAGENTA, CYAN, BLACK];
    macro_rules! draw {
        ($chart:expr) => {{
            let mut chart = $chart;
            chart
                .configure_mesh()
                .x_desc(spec.x_label)
                .y_desc(spec.y_label)
                .label_style((FONT, 14))
                .draw()
                .map_err(|e| backend_err(&e))?;
            for (k, s) in series.iter().enumerate() {
                let color = colors[k % colors.len()];
                chart
                    .draw_series(LineSeries::new(
                        s.points.iter().copied().filter(keep),
                        color.stroke_width(2),
                    ))
                    .map_err(|e| backend_err(&e))?
                    .label(s.label)
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                    });
            }
            chart
                .configure_series_labels()
                .label_font((FONT, 14))
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| backend_err(&e))?;
        }};
    }
    let mut builder = ChartBuilder::on(root);
    builder
        .caption(spec.title, (FONT, 20))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(80);
    if spec.log_y {
        draw!(
            builder
                .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
                .map_err(|e| backend_err(&e))?
        );
    } else {
        draw!(
            builder
                .build_cartesian_2d(x0..x1, y0..y1)
                .map_err(|e| backend_err(&e))?
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_png_and_refuses_empty_input() {
        let dir = std::env::temp_dir().join(format!("wrenchpilot-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("curve.png");
        let pts: Vec<(f64, f64)> = (1..50).map(|k| (k as f64, 1.0 / k as f64)).collect();
        let spec = PlotSpec {
            title: "loss",
            x_label: "epoch",
            y_label: "MSE",
            log_y: true,
        };
        line_plot(
            &path,
            &spec,
            &[Series {
                label: "train",
                points: &pts,
            }],
        )
        .unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        let err = line_plot(
            &path,
            &spec,
            &[Series {
                label: "x",
                points: &[(1.0, f64::NAN)],
            }],
        )
        .unwrap_err();
        assert!(matches!(err, PlotError::Empty { .. }));
    }
}
