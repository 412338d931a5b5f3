//! SVG charts drawn on the server (maud, so every label is escaped): the `gamma × lambda_cos`
//! heatmap and a grouped bar chart. Each is a standalone SVG document (it carries its
//! namespace), so the report writes it to a file and the dashboard inlines it.
//!
//! Hand-written rather than through a plotting crate because each heatmap cell carries a
//! hover title and `data-*` attributes (the browser test reads the values back from them).

use crate::summary::{Heatmap, axis_label};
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

/// The heatmap: its rows axis (γ by default) down, its columns axis (λ_cos) across, the mean
/// over seeds in each cell with its standard deviation below (mean ± std to four decimals and
/// the count of seeds on hover), the best cell outlined in red, cells missing seeds dashed.
/// Colours span the grid's own range.
pub fn heatmap_svg(map: &Heatmap, metric_label: &str) -> Markup {
    let values: Vec<f64> = map.cells.iter().filter_map(|c| c.value).collect();
    let lo = values.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let span = if hi > lo { hi - lo } else { 1.0 };
    let best = map.best().map(|c| (c.row, c.column));
    let (rows_label, columns_label) = (axis_label(&map.rows_axis), axis_label(&map.columns_axis));
    // Wide enough for the title and the baseline note below the grid.
    let width = (LEFT + CELL_W * map.columns.len() as f64 + 20.0).max(480.0);
    let height = TOP + CELL_H * map.rows.len() as f64 + 40.0;
    html! {
        svg xmlns="http://www.w3.org/2000/svg" class="heatmap" width=(width) height=(height)
            viewBox={"0 0 " (width) " " (height)} font-family="sans-serif" font-size="13"
            data-metric=(map.metric) data-rows-axis=(map.rows_axis) data-columns-axis=(map.columns_axis) {
            title { (metric_label) " over " (rows_label) " × " (columns_label) " (" (map.title) ")" }
            text x=(LEFT) y="16" font-weight="bold" { (metric_label) " · " (map.title) }
            text x=(LEFT + CELL_W * map.columns.len() as f64 / 2.0) y=(TOP - 10.0)
                text-anchor="middle" { (columns_label) }
            text x="14" y=(TOP + CELL_H * map.rows.len() as f64 / 2.0) text-anchor="middle"
                transform={"rotate(-90 14 " (TOP + CELL_H * map.rows.len() as f64 / 2.0) ")"} { (rows_label) }
            @for (j, column) in map.columns.iter().enumerate() {
                text x=(LEFT + CELL_W * (j as f64 + 0.5)) y=(TOP + CELL_H * map.rows.len() as f64 + 16.0)
                    text-anchor="middle" { (axis_value(*column)) }
            }
            @for (i, row) in map.rows.iter().enumerate() {
                text x=(LEFT - 8.0) y=(TOP + CELL_H * (i as f64 + 0.5) + 4.0) text-anchor="end" {
                    (axis_value(*row))
                }
                @for (j, column) in map.columns.iter().enumerate() {
                    @let x = LEFT + CELL_W * j as f64;
                    @let y = TOP + CELL_H * i as f64;
                    @match map.cell(*row, *column) {
                        Some(cell) if cell.value.is_some() => {
                            @let value = cell.value.unwrap_or_default();
                            @let (fill, dark_text) = viridis((value - lo) / span);
                            @let is_best = best == Some((*row, *column));
                            @let short = cell.stat.is_some_and(|s| s.short());
                            g class="cell" data-row=(row) data-column=(column)
                                data-trial=(cell.trial) data-value=(value) data-best=(is_best)
                                data-std=[cell.stat.and_then(|s| s.std)]
                                data-n=[cell.stat.map(|s| s.n)] data-seeds=[cell.stat.map(|s| s.of)]
                                data-short=(short) data-settings=(cell.settings) {
                                title { (cell.trial) ": " (metric_label) " "
                                    (cell.stat.map(|s| s.text(4)).unwrap_or_else(|| format!("{value:.4}")))
                                    @if let Some(stat) = cell.stat { " · " (stat.n) " of " (stat.of) " seeds" }
                                    @if cell.settings > 1 { " · mean over " (cell.settings) " settings" } }
                                rect x=(x) y=(y) width=(CELL_W) height=(CELL_H) fill=(fill)
                                    stroke=(if is_best { "#d00" } else if short { "#333" } else { "#fff" })
                                    stroke-dasharray=[short.then_some("4 3")]
                                    stroke-width=(if is_best || short { 3 } else { 1 }) {}
                                text x=(x + CELL_W / 2.0) y=(y + CELL_H / 2.0 + 4.0) text-anchor="middle"
                                    fill=(if dark_text { "#000" } else { "#fff" })
                                    font-weight=(if is_best { "bold" } else { "normal" }) {
                                    (format!("{value:.3}")) @if is_best { " ★" }
                                }
                                @if let Some(std) = cell.stat.and_then(|s| s.std) {
                                    text x=(x + CELL_W / 2.0) y=(y + CELL_H - 5.0) text-anchor="middle"
                                        font-size="10" fill=(if dark_text { "#000" } else { "#fff" }) {
                                        "± " (format!("{std:.3}"))
                                    }
                                }
                            }
                        }
                        _ => {
                            g class="cell empty" data-row=(row) data-column=(column) {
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

/// A parallel-coordinates chart: one vertical axis per swept parameter and a last one for
/// the metric, one line per setting through its values, coloured by the metric (viridis,
/// the best in red). `lines` are `(setting, values per axis)`, the metric last; each line
/// carries its setting and values as `data-*` attributes.
pub fn parallel_svg(title: &str, axes: &[String], lines: &[(String, Vec<f64>)]) -> Markup {
    const AXIS_GAP: f64 = 140.0;
    const PLOT_H: f64 = 220.0;
    let (left, top) = (50.0, 44.0);
    let width = left * 2.0 + AXIS_GAP * (axes.len().max(2) - 1) as f64;
    let height = top + PLOT_H + 40.0;
    let range = |k: usize| {
        let values = lines.iter().map(|(_, v)| v[k]).filter(|v| v.is_finite());
        let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
        if hi > lo {
            (lo, hi)
        } else {
            (lo - 0.5, lo + 0.5)
        }
    };
    let ranges: Vec<(f64, f64)> = (0..axes.len()).map(range).collect();
    let x = |k: usize| left + AXIS_GAP * k as f64;
    let y = |k: usize, v: f64| {
        let (lo, hi) = ranges[k];
        top + PLOT_H * (1.0 - (v - lo) / (hi - lo))
    };
    let metric = axes.len().saturating_sub(1);
    let best = lines
        .iter()
        .map(|(_, v)| v[metric])
        .fold(f64::NEG_INFINITY, f64::max);
    html! {
        svg xmlns="http://www.w3.org/2000/svg" class="parallel" width=(width) height=(height)
            viewBox={"0 0 " (width) " " (height)} font-family="sans-serif" font-size="12" {
            title { (title) }
            text x=(left) y="16" font-weight="bold" { (title) }
            @for (k, axis) in axes.iter().enumerate() {
                line x1=(x(k)) y1=(top) x2=(x(k)) y2=(top + PLOT_H) stroke="#333" {}
                text x=(x(k)) y=(top - 10.0) text-anchor="middle" font-weight="bold" { (axis) }
                text x=(x(k) + 4.0) y=(top + 4.0) { (format!("{}", ranges[k].1)) }
                text x=(x(k) + 4.0) y=(top + PLOT_H) { (format!("{}", ranges[k].0)) }
            }
            @for (setting, values) in lines {
                @let (lo, hi) = ranges[metric];
                @let is_best = values[metric] == best;
                @let colour = if is_best { "#d00".to_string() } else { viridis((values[metric] - lo) / (hi - lo)).0 };
                @let points: Vec<String> = values.iter().enumerate().map(|(k, v)| format!("{:.2},{:.2}", x(k), y(k, *v))).collect();
                @let shown: Vec<String> = values.iter().map(|v| v.to_string()).collect();
                polyline class="setting" data-setting=(setting) data-values=(shown.join(" "))
                    points=(points.join(" ")) fill="none" stroke=(colour)
                    stroke-width=(if is_best { 3.0 } else { 1.5 }) stroke-opacity="0.85" {
                    title { (setting) ": " (format!("{:.4}", values[metric])) }
                }
            }
        }
    }
}

/// Training curves: the mean loss per epoch of each setting as a line, the band between its
/// lowest and highest seed shaded, one colour per setting (legend on the right). Each line
/// carries its setting and points as `data-*` attributes.
pub fn training_svg(title: &str, curves: &[crate::training::SettingCurve]) -> Markup {
    const PLOT_W: f64 = 520.0;
    const PLOT_H: f64 = 240.0;
    let (left, top) = (64.0, 36.0);
    let legend_w = 300.0;
    let width = left + PLOT_W + 24.0 + legend_w;
    let height = (top + PLOT_H + 44.0).max(top + 18.0 * curves.len() as f64 + 8.0);
    let epochs = curves
        .iter()
        .map(|c| c.points.len())
        .max()
        .unwrap_or(0)
        .max(2);
    let lo = curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.low))
        .fold(f64::INFINITY, f64::min);
    let hi = curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.high))
        .fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = if lo.is_finite() && hi > lo {
        (lo, hi)
    } else {
        (lo.min(0.0), lo.max(0.0) + 1.0)
    };
    let x = |epoch: usize| left + PLOT_W * epoch as f64 / (epochs - 1) as f64;
    let y = |loss: f64| top + PLOT_H * (1.0 - (loss - lo) / (hi - lo));
    let colour = |i: usize| {
        let (c, _) = viridis(if curves.len() > 1 {
            0.85 * i as f64 / (curves.len() - 1) as f64
        } else {
            0.0
        });
        c
    };
    html! {
        svg xmlns="http://www.w3.org/2000/svg" class="training" width=(width) height=(height)
            viewBox={"0 0 " (width) " " (height)} font-family="sans-serif" font-size="12" {
            title { (title) }
            text x=(left) y="18" font-weight="bold" { (title) }
            rect x=(left) y=(top) width=(PLOT_W) height=(PLOT_H) fill="none" stroke="#999" {}
            @for tick in 0..=4 {
                @let v = lo + (hi - lo) * tick as f64 / 4.0;
                line x1=(left - 4.0) y1=(y(v)) x2=(left + PLOT_W) y2=(y(v)) stroke="#e4e4e4" {}
                text x=(left - 6.0) y=(y(v) + 4.0) text-anchor="end" { (format!("{v:.3}")) }
            }
            @for tick in 0..=4usize {
                @let e = (epochs - 1) * tick / 4;
                text x=(x(e)) y=(top + PLOT_H + 16.0) text-anchor="middle" { (e + 1) }
            }
            text x=(left + PLOT_W / 2.0) y=(top + PLOT_H + 34.0) text-anchor="middle" { "epoch" }
            text x="14" y=(top + PLOT_H / 2.0) text-anchor="middle"
                transform={"rotate(-90 14 " (top + PLOT_H / 2.0) ")"} { "loss (mean over scenes)" }
            @for (i, curve) in curves.iter().enumerate() {
                @let band: Vec<String> = curve.points.iter().map(|p| format!("{:.2},{:.2}", x(p.epoch), y(p.high)))
                    .chain(curve.points.iter().rev().map(|p| format!("{:.2},{:.2}", x(p.epoch), y(p.low))))
                    .collect();
                @let line: Vec<String> = curve.points.iter().map(|p| format!("{:.2},{:.2}", x(p.epoch), y(p.mean))).collect();
                @let losses: Vec<String> = curve.points.iter().map(|p| p.mean.to_string()).collect();
                g class="curve" data-setting=(curve.setting) data-seeds=(curve.seeds)
                    data-loss=(losses.join(" ")) {
                    title { (curve.label) " (" (curve.setting) "): " (curve.seeds) " seeds, final loss "
                        (curve.points.last().map(|p| format!("{:.5}", p.mean)).unwrap_or_default()) }
                    @if curve.seeds > 1 {
                        polygon points=(band.join(" ")) fill=(colour(i)) fill-opacity="0.18" stroke="none" {}
                    }
                    polyline points=(line.join(" ")) fill="none" stroke=(colour(i)) stroke-width="2" {}
                    // Markers where the points are few (a one-epoch curve is only a marker).
                    @if curve.points.len() <= 40 {
                        @for p in &curve.points {
                            circle cx=(format!("{:.2}", x(p.epoch))) cy=(format!("{:.2}", y(p.mean))) r="3" fill=(colour(i)) {}
                        }
                    }
                }
                rect x=(left + PLOT_W + 24.0) y=(top + 18.0 * i as f64) width="12" height="12" fill=(colour(i)) {}
                text x=(left + PLOT_W + 42.0) y=(top + 10.0 + 18.0 * i as f64) { (curve.label) }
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
            rows_axis: "gamma".into(),
            columns_axis: "lambda_cos".into(),
            rows: vec![0.0, 3.0],
            columns: vec![1.0],
            cells: vec![
                HeatmapCell {
                    row: 0.0,
                    column: 1.0,
                    trial: "<b>a</b>".into(),
                    settings: 1,
                    value: Some(0.25),
                    stat: crate::summary::Stat::of(&[0.25], 2),
                },
                HeatmapCell {
                    row: 3.0,
                    column: 1.0,
                    trial: "b".into(),
                    settings: 1,
                    value: Some(0.5),
                    stat: crate::summary::Stat::of(&[0.4, 0.6], 2),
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
        // The spread below the mean and on hover; the cell with one of two seeds is dashed.
        assert!(svg.contains("± 0.141"), "{svg}");
        assert!(
            svg.contains("b: mIoU 0.5000 ± 0.1414 · 2 of 2 seeds"),
            "{svg}"
        );
        assert!(
            svg.contains(r#"data-n="1" data-seeds="2" data-short="true""#),
            "{svg}"
        );
        assert_eq!(svg.matches("stroke-dasharray").count(), 1, "{svg}");
    }
}
