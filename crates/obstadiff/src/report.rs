//! Result files of an evaluation: `trials.csv`, `summary.json`, and the paper's Table 1
//! layout as `table.md` / `table.csv` (one row per method).

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use obstadiff_core::env::Setting;
use obstadiff_core::metrics::{GroupSummary, Summary, TrialOutcome};

use crate::files::{csv_text, write_text};

/// Column names of `trials.csv`.
pub const TRIALS_HEADER: [&str; 14] = [
    "setting",
    "trial",
    "success",
    "collision",
    "violation",
    "completion_time_s",
    "smoothness_1e4",
    "switch_step",
    "replay_entry",
    "min_clearance_m",
    "mean_inference_ms",
    "bottleneck_offset_mm",
    "bottleneck_angle_deg",
    "redraws",
];

fn opt<T: ToString>(v: &Option<T>) -> String {
    v.as_ref().map(ToString::to_string).unwrap_or_default()
}

fn opt_f(v: Option<f64>, digits: usize) -> String {
    v.map(|x| format!("{x:.digits$}")).unwrap_or_default()
}

/// `trials.csv`: one row per trial, empty cells for values that do not apply.
pub fn trials_csv(trials: &[TrialOutcome]) -> Result<String> {
    csv_text(
        &TRIALS_HEADER,
        trials.iter().map(|t| {
            vec![
                t.setting.clone(),
                t.trial.to_string(),
                t.success.to_string(),
                t.collision.to_string(),
                opt(&t.violation),
                opt_f(t.completion_time_s, 2),
                opt_f(t.smoothness_1e4, 4),
                opt(&t.switch_step),
                opt(&t.replay_entry),
                opt_f(t.min_clearance_m, 4),
                opt_f(t.mean_inference_ms, 2),
                opt_f(t.bottleneck_offset_mm, 1),
                opt_f(t.bottleneck_angle_deg, 2),
                t.redraws.to_string(),
            ]
        }),
    )
}

/// Writes `trials.csv`, `summary.json` and the one-method `table.md` / `table.csv` into `dir`.
pub fn write_eval(dir: &Path, summary: &Summary, trials: &[TrialOutcome]) -> Result<()> {
    write_text(&dir.join("trials.csv"), &trials_csv(trials)?)?;
    write_text(
        &dir.join("summary.json"),
        &serde_json::to_string_pretty(summary).context("serialising summary")?,
    )?;
    write_text(
        &dir.join("table.md"),
        &table_md(std::slice::from_ref(summary)),
    )?;
    write_text(
        &dir.join("table.csv"),
        &table_csv(std::slice::from_ref(summary))?,
    )?;
    Ok(())
}

/// Which way is better for a column.
#[derive(Clone, Copy)]
enum Better {
    High,
    Low,
}

/// The cells of one Table 1 row: (value used for ranking, text shown).
fn row_cells(s: &Summary) -> Vec<Option<(f64, String)>> {
    let rate = |g: Option<&GroupSummary>, tsr: bool| {
        g.map(|g| {
            let (v, k) = if tsr {
                (g.tsr, g.success)
            } else {
                (g.ocr, g.collision)
            };
            (v, format!("{v:.2} ({k}/{})", g.n))
        })
    };
    let settings: Vec<Option<&GroupSummary>> = Setting::EVAL
        .iter()
        .map(|k| s.settings.get(k.name()))
        .collect();
    let mut cells = Vec::new();
    for tsr in [true, false] {
        cells.extend(settings.iter().map(|g| rate(*g, tsr)));
        cells.push(rate(Some(&s.pooled), tsr));
    }
    cells.push(s.pooled.tct_s.map(|v| (v, format!("{v:.2}"))));
    cells.push(s.pooled.smoothness_1e4.map(|v| (v, format!("{v:.2}"))));
    cells
}

const COLUMNS: [Better; 10] = [
    Better::High,
    Better::High,
    Better::High,
    Better::High,
    Better::Low,
    Better::Low,
    Better::Low,
    Better::Low,
    Better::Low,
    Better::Low,
];

/// Table 1 as Markdown: TSR and OCR per setting and pooled (with counts), TCT and
/// smoothness over successful TPG trials; the best value of each column in bold when
/// more than one method is shown.
pub fn table_md(rows: &[Summary]) -> String {
    let cells: Vec<_> = rows.iter().map(row_cells).collect();
    let mut best: Vec<Option<f64>> = vec![None; COLUMNS.len()];
    for (c, better) in COLUMNS.iter().enumerate() {
        for row in &cells {
            if let Some((v, _)) = &row[c] {
                best[c] = Some(match (best[c], better) {
                    (None, _) => *v,
                    (Some(b), Better::High) => b.max(*v),
                    (Some(b), Better::Low) => b.min(*v),
                });
            }
        }
    }
    let mut s = String::from(
        "| Method | TSR TPG (%) ↑ | TSR OLG (%) ↑ | TSR TAG (%) ↑ | TSR Mean (%) ↑ | OCR TPG (%) ↓ | OCR OLG (%) ↓ | OCR TAG (%) ↓ | OCR Mean (%) ↓ | TCT (s) ↓ | Smooth (1e-4) ↓ |\n",
    );
    s.push_str("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for (summary, row) in rows.iter().zip(&cells) {
        let _ = write!(s, "| {} |", summary.method);
        for (c, cell) in row.iter().enumerate() {
            let text = match cell {
                None => "–".to_string(),
                Some((v, t)) if rows.len() > 1 && best[c] == Some(*v) => format!("**{t}**"),
                Some((_, t)) => t.clone(),
            };
            let _ = write!(s, " {text} |");
        }
        s.push('\n');
    }
    s.push_str(
        "\nMean = pooled over all trials (not the mean of the three rates). TCT and smoothness over successful TPG trials.\n",
    );
    s
}

/// Table 1 as CSV, one row per method.
pub fn table_csv(rows: &[Summary]) -> Result<String> {
    let header = [
        "method",
        "tpg_tsr",
        "olg_tsr",
        "tag_tsr",
        "mean_tsr",
        "tpg_ocr",
        "olg_ocr",
        "tag_ocr",
        "mean_ocr",
        "tct_s",
        "smooth_1e4",
        "n",
    ];
    csv_text(
        &header,
        rows.iter().map(|r| {
            let get = |k: &str| r.settings.get(k);
            let f = |v: Option<f64>| opt_f(v, 2);
            vec![
                r.method.clone(),
                f(get("tpg").map(|g| g.tsr)),
                f(get("olg").map(|g| g.tsr)),
                f(get("tag").map(|g| g.tsr)),
                format!("{:.2}", r.pooled.tsr),
                f(get("tpg").map(|g| g.ocr)),
                f(get("olg").map(|g| g.ocr)),
                f(get("tag").map(|g| g.ocr)),
                format!("{:.2}", r.pooled.ocr),
                f(r.pooled.tct_s),
                f(r.pooled.smoothness_1e4),
                r.pooled.n.to_string(),
            ]
        }),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use obstadiff_core::metrics::summarize;

    fn trial(setting: &str, i: usize, success: bool, collision: bool) -> TrialOutcome {
        TrialOutcome {
            setting: setting.into(),
            trial: i,
            success,
            collision,
            violation: (!success).then(|| "timeout".into()),
            completion_time_s: success.then_some(12.5),
            smoothness_1e4: Some(1.0),
            switch_step: success.then_some(40),
            replay_entry: success.then_some(3),
            min_clearance_m: Some(0.01),
            mean_inference_ms: Some(80.0),
            bottleneck_offset_mm: success.then_some(41.25),
            bottleneck_angle_deg: success.then_some(12.5),
            redraws: usize::from(!success),
        }
    }

    fn summaries() -> Vec<Summary> {
        let a: Vec<_> = (0..4)
            .map(|i| trial("tpg", i, i < 3, i == 0))
            .chain([trial("olg", 0, true, false)])
            .collect();
        let b: Vec<_> = (0..4)
            .map(|i| trial("tpg", i, i < 1, i < 2))
            .chain([trial("olg", 0, false, true)])
            .collect();
        vec![summarize("obstadiff", &a), summarize("dp-rgb", &b)]
    }

    #[test]
    fn trials_csv_has_header_and_empty_cells() {
        let csv =
            trials_csv(&[trial("tpg", 0, true, false), trial("tag", 1, false, true)]).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[0], TRIALS_HEADER.join(","));
        assert_eq!(
            lines[1],
            "tpg,0,true,false,,12.50,1.0000,40,3,0.0100,80.00,41.2,12.50,0"
        );
        assert_eq!(
            lines[2],
            "tag,1,false,true,timeout,,1.0000,,,0.0100,80.00,,,1"
        );
        assert!(lines.iter().all(|l| l.split(',').count() == 14));
    }

    #[test]
    fn table_bolds_best_per_column_with_counts() {
        let md = table_md(&summaries());
        let rows: Vec<&str> = md
            .lines()
            .filter(|l| l.starts_with("| obstadiff") || l.starts_with("| dp-rgb"))
            .collect();
        // obstadiff: TPG 3/4 = 75 %, best; dp-rgb TPG OCR 2/4 worse than 1/4.
        assert!(rows[0].contains("**75.00 (3/4)**"), "{}", rows[0]);
        assert!(rows[1].contains(" 25.00 (1/4) "), "{}", rows[1]);
        assert!(rows[0].contains("**80.00 (4/5)**"), "{}", rows[0]);
        // No TAG trials: a dash.
        assert!(rows[0].contains("| – |"));
        // A single method is never bold.
        assert!(!table_md(&summaries()[..1]).contains("**"));
    }

    #[test]
    fn table_csv_columns() {
        let csv = table_csv(&summaries()).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(
            lines[0],
            "method,tpg_tsr,olg_tsr,tag_tsr,mean_tsr,tpg_ocr,olg_ocr,tag_ocr,mean_ocr,tct_s,smooth_1e4,n"
        );
        assert_eq!(
            lines[1],
            "obstadiff,75.00,100.00,,80.00,25.00,0.00,,20.00,12.50,1.00,5"
        );
    }

    #[test]
    fn eval_files_round_trip() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        let s = &summaries()[0];
        write_eval(dir, s, &[trial("tpg", 0, true, false)]).unwrap();
        let text = std::fs::read_to_string(dir.join("summary.json")).unwrap();
        assert_eq!(&serde_json::from_str::<Summary>(&text).unwrap(), s);
        assert!(
            std::fs::read_to_string(dir.join("table.md"))
                .unwrap()
                .contains("obstadiff")
        );
        let csv = std::fs::read_to_string(dir.join("table.csv")).unwrap();
        assert!(csv.lines().nth(1).unwrap().starts_with("obstadiff,"));
    }
}
