//! The lifelong run's report: `report.md` (Table I CKLD, Table III RMSE after the last
//! task, the continual-learning metrics, the error matrices) and the figure of RMSE
//! through the chain per task (the paper's Fig. 7).

use super::runner::LifelongResults;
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
         Replay-buffer budget of ER/DER++/MIR/A-GEM: {} (the GRTP generator's weights + condition bank \
         unless set). Task model: {} parameters.\n",
        r.tasks.len(),
        r.strategies.len(),
        r.tasks.join(" → "),
        r.config.seed,
        bytes(r.memory_budget_bytes),
        bytes(r.model_bytes)
    );
    if let Some(c) = &r.ckld {
        let _ = writeln!(
            s,
            "## Table I: CKLD between tasks\n\nCKLD(row ‖ column), nats, conditions from the row task's test split, ± standard error.\n\n{}",
            c.markdown_table()
        );
    }
    let _ = writeln!(s, "## Table III: RMSE (m) after the last task\n");
    let mut head = String::from("| task | strategy |");
    let mut rule = String::from("|---|---|");
    for h in &r.horizons_s {
        let _ = write!(head, " {h} s |");
        rule.push_str("---:|");
    }
    let _ = writeln!(s, "{head}\n{rule}");
    for (j, task) in r.tasks.iter().enumerate() {
        for st in &r.strategies {
            let last = st.stages.last().expect("every strategy has stages");
            let cells: Vec<String> = last.errors[j]
                .rmse_m
                .iter()
                .map(|v| format!("{v:.3}"))
                .collect();
            let _ = writeln!(s, "| {task} | {} | {} |", st.name, cells.join(" | "));
        }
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

/// RMSE at 5 s on each task after every stage, one panel per task and one line per
/// strategy, from the stage the task arrives on.
pub fn chain_figure(r: &LifelongResults, out: &Path) -> Result<()> {
    let n = r.tasks.len();
    let names: Vec<&str> = r.strategies.iter().map(|s| s.name.as_str()).collect();
    crate::report::panel_figure(out, &names, n, |j, area| {
        let top = r
            .strategies
            .iter()
            .flat_map(|s| s.error_matrix_m.iter().skip(j).map(move |row| row[j]))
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
        for (k, st) in r.strategies.iter().enumerate() {
            let points: Vec<(f64, f64)> = st
                .error_matrix_m
                .iter()
                .enumerate()
                .skip(j)
                .map(|(i, row)| ((i + 1) as f64, row[j].min(top)))
                .collect();
            crate::report::dotted_line(&mut chart, points, k)?;
        }
        Ok(())
    })
}
