//! SVG charts drawn on the server (maud, so every label is escaped): the `gamma × lambda_cos`
//! heatmap and a grouped bar chart. Each is a standalone SVG document (it carries its
//! namespace), so the report writes it to a file and the dashboard inlines it.
//!
//! Hand-written rather than through a plotting crate because each heatmap cell carries a
//! hover title and `data-*` attributes (the browser test reads the values back from them).

use crate::summary::Heatmap;
use maud::{Markup, html};

/// Viridis, sampled at eight points (enough for a smooth ramp by linear interpolation).
const VIRIDIS: [[f64; 3]; 8] = [
    [68.0, 1.0, 84.0],
    [70.0, 50.0, 127.0],
    [54.0, 92.0, 141.0],
    [39.0, 127.0, 142.0],
    [31.0, 161.0, 135.0],
    [74.0, 194.0, 109.0],
    [159.0, 218.0, 58.0],
    [253.0, 231.0, 37.0],
];

/// The colour of `t` in [0, 1] and whether dark text reads on it.
pub fn viridis(t: f64) -> (String, bool) {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * (VIRIDIS.len() - 1) as f64;
    let i = (x.floor() as usize).min(VIRIDIS.len() - 2);
    let f = x - i as f64;
    let c: Vec<u8> = (0..3)
        .map(|k| (VIRIDIS[i][k] + f * (VIRIDIS[i + 1][k] - VIRIDIS[i][k])).round() as u8)
        .collect();
    let luminance = 0.2126 * c[0] as f64 + 0.7152 * c[1] as f64 + 0.0722 * c[2] as f64;
    (
        format!("#{:02x}{:02x}{:02x}", c[0], c[1], c[2]),
        luminance > 140.0,
    )
}

/// A number as the axes show it (`0.5`, `3`, `10`).
pub fn axis_value(value: f64) -> String {
    format!("{value}")
}

const CELL_W: f64 = 84.0;
const CELL_H: f64 = 44.0;
const LEFT: f64 = 70.0;
const TOP: f64 = 48.0;

/// The heatmap: γ down the rows, λ_cos across the columns, the value in each cell (four
/// decimals on hover), the best cell outlined. Colours span the grid's own range.
pub fn heatmap_svg(map: &Heatmap, metric_label: &str) -> Markup {
    let values: Vec<f64> = map.cells.iter().filter_map(|c| c.value).collect();
    let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let span = if hi > lo { hi - lo } else { 1.0 };
    let best = map.best().map(|c| (c.gamma, c.lambda_cos));
    // Wide enough for the title and the baseline note below the grid.
    let width = (LEFT + CELL_W * map.lambdas.len() as f64 + 20.0).max(480.0);
    let height = TOP + CELL_H * map.gammas.len() as f64 + 40.0;
    html! {
        svg xmlns="http://www.w3.org/2000/svg" class="heatmap" width=(width) height=(height)
            viewBox={"0 0 " (width) " " (height)} font-family="sans-serif" font-size="13"
            data-metric=(map.metric) {
            title { (metric_label) " over γ × λ_cos (" (map.title) ")" }
            text x=(LEFT) y="16" font-weight="bold" { (metric_label) " · " (map.title) }
            text x=(LEFT + CELL_W * map.lambdas.len() as f64 / 2.0) y=(TOP - 10.0)
                text-anchor="middle" { "λ_cos" }
            text x="14" y=(TOP + CELL_H * map.gammas.len() as f64 / 2.0) text-anchor="middle"
                transform={"rotate(-90 14 " (TOP + CELL_H * map.gammas.len() as f64 / 2.0) ")"} { "γ" }
            @for (j, lambda) in map.lambdas.iter().enumerate() {
                text x=(LEFT + CELL_W * (j as f64 + 0.5)) y=(TOP + CELL_H * map.gammas.len() as f64 + 16.0)
                    text-anchor="middle" { (axis_value(*lambda)) }
            }
            @for (i, gamma) in map.gammas.iter().enumerate() {
                text x=(LEFT - 8.0) y=(TOP + CELL_H * (i as f64 + 0.5) + 4.0) text-anchor="end" {
                    (axis_value(*gamma))
                }
                @for (j, lambda) in map.lambdas.iter().enumerate() {
                    @let x = LEFT + CELL_W * j as f64;
                    @let y = TOP + CELL_H * i as f64;
                    @match map.cell(*gamma, *lambda) {
                        Some(cell) if cell.value.is_some() => {
                            @let value = cell.value.unwrap_or_default();
                            @let (fill, dark_text) = viridis((value - lo) / span);
                            @let is_best = best == Some((*gamma, *lambda));
                            g class="cell" data-gamma=(gamma) data-lambda-cos=(lambda)
                                data-trial=(cell.trial) data-value=(value) data-best=(is_best) {
                                title { (cell.trial) ": " (metric_label) " " (format!("{value:.4}")) }
                                rect x=(x) y=(y) width=(CELL_W) height=(CELL_H) fill=(fill)
                                    stroke=(if is_best { "#d00" } else { "#fff" })
                                    stroke-width=(if is_best { 3 } else { 1 }) {}
                                text x=(x + CELL_W / 2.0) y=(y + CELL_H / 2.0 + 4.0) text-anchor="middle"
                                    fill=(if dark_text { "#000" } else { "#fff" })
                                    font-weight=(if is_best { "bold" } else { "normal" }) {
                                    (format!("{value:.3}")) @if is_best { " ★" }
                                }
                            }
                        }
                        _ => {
                            g class="cell empty" data-gamma=(gamma) data-lambda-cos=(lambda) {
                                title { "no result yet" }
                                rect x=(x) y=(y) width=(CELL_W) height=(CELL_H) fill="#eee" stroke="#fff" {}
                                text x=(x + CELL_W / 2.0) y=(y + CELL_H / 2.0 + 4.0) text-anchor="middle" fill="#999" { "–" }
                            }
                        }
                    }
                }
            }
            @if let Some(baseline) = map.baseline {
                text x=(LEFT) y=(height - 6.0) fill="#444" {
                    "baseline (lift only): " (format!("{baseline:.3}")) " · colours span "
                    (format!("{lo:.3}")) "–" (format!("{hi:.3}"))
                }
            }
        }
    }
}

/// One group of bars (e.g. one noise level) with one bar per series.
#[derive(Debug, Clone, PartialEq)]
pub struct BarGroup {
    pub label: String,
    pub values: Vec<Option<f64>>,
}

/// A grouped bar chart of values in [0, 1] (or any non-negative range), one colour per series.
pub fn bar_chart_svg(title: &str, series: &[String], groups: &[BarGroup]) -> Markup {
    const BAR_W: f64 = 34.0;
    const PLOT_H: f64 = 200.0;
    let top = 40.0;
    let left = 50.0;
    let group_w = BAR_W * series.len() as f64 + 30.0;
    let width = left + group_w * groups.len() as f64 + 160.0;
    let height = top + PLOT_H + 50.0;
    let max = groups
        .iter()
        .flat_map(|g| g.values.iter().flatten())
        .copied()
        .fold(0.0f64, f64::max);
    let max = if max > 0.0 { max * 1.1 } else { 1.0 };
    let colours = ["#3b6fb6", "#e08a2c", "#4a9c5d", "#b04a8a"];
    html! {
        svg xmlns="http://www.w3.org/2000/svg" class="bars" width=(width) height=(height)
            viewBox={"0 0 " (width) " " (height)} font-family="sans-serif" font-size="12" {
            title { (title) }
            text x=(left) y="16" font-weight="bold" { (title) }
            line x1=(left) y1=(top + PLOT_H) x2=(width - 150.0) y2=(top + PLOT_H) stroke="#333" {}
            @for tick in 0..=4 {
                @let v = max * tick as f64 / 4.0;
                @let y = top + PLOT_H - PLOT_H * tick as f64 / 4.0;
                line x1=(left - 4.0) y1=(y) x2=(width - 150.0) y2=(y) stroke="#ddd" {}
                text x=(left - 6.0) y=(y + 4.0) text-anchor="end" { (format!("{v:.2}")) }
            }
            @for (g, group) in groups.iter().enumerate() {
                @let x0 = left + 15.0 + group_w * g as f64;
                @for (s, value) in group.values.iter().enumerate() {
                    @if let Some(value) = value {
                        @let h = PLOT_H * value / max;
                        rect x=(x0 + BAR_W * s as f64) y=(top + PLOT_H - h) width=(BAR_W - 4.0)
                            height=(h) fill=(colours[s % colours.len()]) {
                            title { (group.label) " · " (series[s]) ": " (format!("{value:.4}")) }
                        }
                    }
                }
                text x=(x0 + BAR_W * series.len() as f64 / 2.0) y=(top + PLOT_H + 16.0)
                    text-anchor="middle" { (group.label) }
            }
            @for (s, name) in series.iter().enumerate() {
                rect x=(width - 140.0) y=(top + 18.0 * s as f64) width="12" height="12"
                    fill=(colours[s % colours.len()]) {}
                text x=(width - 122.0) y=(top + 10.0 + 18.0 * s as f64) { (name) }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::summary::HeatmapCell;

    #[test]
    fn viridis_ends_and_contrast() {
        assert_eq!(viridis(0.0).0, "#440154");
        assert_eq!(viridis(1.0).0, "#fde725");
        assert!(!viridis(0.0).1, "white text on dark purple");
        assert!(viridis(1.0).1, "dark text on yellow");
        assert_eq!(viridis(f64::NAN).0, "#440154");
    }

    #[test]
    fn heatmap_marks_the_best_cell_and_escapes_names() {
        let map = Heatmap {
            title: "t".into(),
            metric: "miou".into(),
            gammas: vec![0.0, 3.0],
            lambdas: vec![1.0],
            cells: vec![
                HeatmapCell {
                    gamma: 0.0,
                    lambda_cos: 1.0,
                    trial: "<b>a</b>".into(),
                    value: Some(0.25),
                },
                HeatmapCell {
                    gamma: 3.0,
                    lambda_cos: 1.0,
                    trial: "b".into(),
                    value: Some(0.5),
                },
            ],
            baseline: Some(0.2),
        };
        let svg = heatmap_svg(&map, "mIoU").into_string();
        assert!(
            svg.contains(r#"data-trial="b" data-value="0.5" data-best="true""#),
            "{svg}"
        );
        assert!(svg.contains(r#"data-value="0.25" data-best="false""#));
        assert!(svg.contains("&lt;b&gt;a&lt;/b&gt;") && !svg.contains("<b>a"));
        assert!(svg.contains("0.500 ★"));
    }
}
