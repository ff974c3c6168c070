//! The lifelong run's report: `report.md` (the headline sentences, Table III RMSE after
//! the last task, the figure of RMSE through the chain per task (the paper's Fig. 7),
//! Table I CKLD, the continual-learning metrics, the error matrices) and that figure.

use super::runner::LifelongResults;
use crate::report::LineStyle;
use crate::strategies::Strategy;
use anyhow::Result;
use plotters::prelude::*;
use std::fmt::Write as _;
use std::path::Path;

fn opt(v: Option<f64>) -> String {
    v.map_or("–".into(), |v| format!("{v:+.3}"))
}

fn bytes(b: u64) -> String {
    if b >= 1 << 20 {
        format!("{:.2} MB", b as f64 / (1u64 << 20) as f64)
    } else {
        format!("{:.1} kB", b as f64 / 1024.0)
    }
}

/// The Markdown report of `r`; `figures` are relative paths of the PNGs to link.
pub fn markdown(r: &LifelongResults, figures: &[(&str, String)]) -> String {
    let mut s = String::new();
    // Writing to a String cannot fail.
    let _ = writeln!(
        s,
        "# Lifelong trajectory prediction: {} tasks, {} strategies\n\n\
         Chain: {}. Seed {}. RMSE in metres on each task's real test split. \
         Replay-buffer budget of ER/DER++/MIR/A-GEM: {} (the GRTP memory: generator, condition bank and, \
         when merges continue the old GAN, its discriminator; unless set). Task model: {} parameters.\n",
        r.tasks.len(),
        r.strategies.len(),
        r.tasks.join(" → "),
        r.config.seed,
        bytes(r.memory_budget_bytes),
        bytes(r.model_bytes)
    );
    if !r.summary.sentences.is_empty() {
        let _ = writeln!(s, "{}\n", r.summary.sentences.join(" "));
    }
    table_iii(&mut s, r);
    if let Some((title, path)) = figures.first() {
        let _ = writeln!(s, "\n![{title}]({path})\n");
    }
    if let Some(c) = &r.ckld {
        let _ = writeln!(
            s,
            "## Table I: CKLD between tasks\n\nCKLD(row ‖ column), nats, conditions from the row task's test split, ± standard error.\n\n{}",
            c.markdown_table()
        );
    }
    let _ = writeln!(
        s,
        "\n## Continual-learning metrics (RMSE at 5 s, m)\n\n\
         BWT = mean over old tasks of (final − just-learned) error: positive = forgetting. \
         Forgetting = final − best earlier error. FWT = untrained − error before the task is seen: \
         positive = earlier tasks help. Intransigence = error just after learning a task − JT's: \
         positive = learns new tasks worse than joint training. Memory = bytes kept besides the task model.\n\n\
         | strategy | final mean RMSE | BWT | forgetting | FWT | intransigence | memory | wall time (s) |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|"
    );
    for st in &r.strategies {
        let m = &st.metrics;
        let _ = writeln!(
            s,
            "| {} | {:.3} | {} | {} | {} | {} | {} | {:.0} |",
            st.name,
            m.final_rmse_m,
            opt(m.bwt_m),
            opt(m.forgetting_m),
            opt(m.fwt_m),
            opt(m.intransigence_m),
            bytes(st.memory_bytes),
            st.seconds
        );
    }
    let _ = writeln!(
        s,
        "\n## Error matrices (RMSE at 5 s, m; row = after stage, column = task)\n"
    );
    for st in &r.strategies {
        let _ = writeln!(
            s,
            "**{}**\n\n| after | {} |\n|---|{}",
            st.name,
            r.tasks.join(" | "),
            "---:|".repeat(r.tasks.len())
        );
        for (i, row) in st.error_matrix_m.iter().enumerate() {
            let cells: Vec<String> = row.iter().map(|v| format!("{v:.2}")).collect();
            let _ = writeln!(s, "| {} | {} |", r.tasks[i], cells.join(" | "));
        }
        s.push('\n');
    }
    let _ = writeln!(s, "## Figures\n");
    for (title, path) in figures {
        let _ = writeln!(s, "- {title}: ![{title}]({path})");
    }
    s
}

/// Table III: every strategy's RMSE per task and horizon after the last task, the
/// best entry other than JT's in bold, and the constant-velocity baseline below.
fn table_iii(s: &mut String, r: &LifelongResults) {
    let _ = writeln!(
        s,
        "## Table III: RMSE (m) after the last task\n\n\
         Bold: the best strategy other than JT (which keeps every task's data) per task \
         and horizon. CV: the constant-velocity Kalman baseline, for reference.\n"
    );
    let mut head = String::from("| task | strategy |");
    let mut rule = String::from("|---|---|");
    for h in &r.horizons_s {
        let _ = write!(head, " {h} s |");
        rule.push_str("---:|");
    }
    let _ = writeln!(s, "{head}\n{rule}");
    let finals = |j: usize| {
        r.strategies.iter().map(move |st| {
            let last = st.stages.last().expect("every strategy has stages");
            (st.name.as_str(), &last.errors[j].rmse_m)
        })
    };
    for (j, task) in r.tasks.iter().enumerate() {
        let best: Vec<f64> = (0..r.horizons_s.len())
            .map(|h| {
                finals(j)
                    .filter(|(name, _)| *name != Strategy::Jt.name())
                    .map(|(_, v)| v[h])
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        for (name, values) in finals(j) {
            let cells: Vec<String> = values
                .iter()
                .zip(&best)
                .map(|(&v, &b)| {
                    if name != Strategy::Jt.name() && v == b {
                        format!("**{v:.3}**")
                    } else {
                        format!("{v:.3}")
                    }
                })
                .collect();
            let _ = writeln!(s, "| {task} | {name} | {} |", cells.join(" | "));
        }
        if let Some(cv) = r.cv.get(j) {
            let cells: Vec<String> = cv.rmse_m.iter().map(|v| format!("{v:.3}")).collect();
            let _ = writeln!(s, "| {task} | *CV* | {} |", cells.join(" | "));
        }
    }
}

/// How a strategy's line is drawn in the chain figure: JT, FT, ER and the paper's GRTP
/// rows bold and in colours of their own, the +R variants lighter, the other baselines
/// thin and pale.
fn strategy_style(name: &str, k: usize) -> LineStyle {
    let bold = |r, g, b| LineStyle::solid(RGBColor(r, g, b).to_rgba(), 3);
    match Strategy::from_name(name).ok() {
        Some(Strategy::Jt) => bold(0, 0, 0),
        Some(Strategy::Ft) => bold(215, 25, 28),
        Some(Strategy::Er) => bold(30, 100, 220),
        Some(Strategy::GrtpD) => bold(0, 150, 60),
        Some(Strategy::GrtpT) => bold(150, 40, 190),
        Some(Strategy::GrtpDReal) => LineStyle::solid(RGBColor(120, 200, 130).to_rgba(), 2),
        Some(Strategy::GrtpTReal) => LineStyle::solid(RGBColor(200, 150, 230).to_rgba(), 2),
        _ => LineStyle::solid(Palette99::pick(k).mix(0.45), 1),
    }
}

/// The constant-velocity reference line.
fn cv_style() -> LineStyle {
    LineStyle {
        colour: RGBColor(110, 110, 110).to_rgba(),
        width: 2,
        dashed: true,
    }
}

/// RMSE at 5 s on each task after every stage, one panel per task and one line per
/// strategy, from the stage the task arrives on, with the constant-velocity baseline
/// as a dashed line.
pub fn chain_figure(r: &LifelongResults, out: &Path) -> Result<()> {
    let n = r.tasks.len();
    let mut labels: Vec<(&str, LineStyle)> = r
        .strategies
        .iter()
        .enumerate()
        .map(|(k, s)| (s.name.as_str(), strategy_style(&s.name, k)))
        .collect();
    labels.push(("CV", cv_style()));
    let cv: Vec<f64> = r.cv.iter().map(|e| e.last_rmse_m()).collect();
    crate::report::panel_figure(out, &labels, n, |j, area| {
        let top = r
            .strategies
            .iter()
            .flat_map(|s| s.error_matrix_m.iter().skip(j).map(move |row| row[j]))
            .chain(cv.get(j).copied())
            .filter(|v| v.is_finite())
            .fold(0f64, f64::max)
            * 1.1;
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!("RMSE@5s on {}", r.tasks[j]),
                crate::report::caption_style(),
            )
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(44)
            .build_cartesian_2d(0.8f64..n as f64 + 0.2, 0f64..top.max(1e-3))?;
        chart
            .configure_mesh()
            .x_labels(n)
            .x_label_formatter(&|v| format!("{}", v.round() as usize))
            .x_desc("after stage")
            .y_desc("m")
            .draw()?;
        if let Some(&v) = cv.get(j).filter(|v| v.is_finite()) {
            let line = vec![(0.8, v), (n as f64 + 0.2, v)];
            crate::report::styled_line(&mut chart, line, &cv_style())?;
        }
        // The pale baselines first, so that the bold lines are drawn over them.
        let mut order: Vec<usize> = (0..r.strategies.len()).collect();
        order.sort_by_key(|&k| labels[k].1.width);
        for k in order {
            let st = &r.strategies[k];
            let points: Vec<(f64, f64)> = st
                .error_matrix_m
                .iter()
                .enumerate()
                .skip(j)
                .map(|(i, row)| ((i + 1) as f64, row[j].min(top)))
                .collect();
            crate::report::styled_line(&mut chart, points, &labels[k].1)?;
        }
        Ok(())
    })
}
