//! The CLI's drawing of [`crate::progress`]: one bar per open task on stderr, with units done
//! and total, rate and time left, drawn only when stderr is a terminal (indicatif hides its
//! stderr target otherwise, so logs and CI output get nothing but the commands' own lines).

use crate::progress::Sink;
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// Draws the library's tasks as indicatif bars.
pub struct Bars {
    multi: MultiProgress,
    /// The open bars by task id, with their labels.
    bars: Mutex<HashMap<u64, (ProgressBar, String)>>,
}

impl Bars {
    /// Bars on stderr (hidden unless stderr is a terminal).
    pub fn stderr() -> Bars {
        Bars::with_target(ProgressDrawTarget::stderr())
    }

    /// Bars on a given draw target (tests draw to a hidden or in-memory target).
    pub fn with_target(target: ProgressDrawTarget) -> Bars {
        Bars {
            multi: MultiProgress::with_draw_target(target),
            bars: Mutex::new(HashMap::new()),
        }
    }
}

/// The bar's template for a task counting `unit`: label, bar, done/total unit, rate, elapsed
/// and time left. Without a total yet: a spinner with the count.
fn style(unit: &str, known_total: bool) -> ProgressStyle {
    let unit = unit.replace(['{', '}'], "");
    let template = if known_total {
        format!(
            "{{msg}} [{{bar:30}}] {{pos}}/{{len}} {unit}, {{rate}}/s, {{elapsed}} ({{eta}} left)"
        )
    } else {
        format!("{{spinner}} {{msg}}: {{pos}} {unit}, {{elapsed}}")
    };
    ProgressStyle::with_template(&template)
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .with_key(
            "rate",
            |state: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                let rate = state.per_sec();
                let _ = match rate {
                    r if r >= 100.0 => write!(w, "{r:.0}"),
                    r if r >= 1.0 => write!(w, "{r:.1}"),
                    r => write!(w, "{r:.2}"),
                };
            },
        )
}

impl Sink for Bars {
    fn begin(&self, id: u64, label: &str, unit: &str, total: u64) {
        let bar = self.multi.add(ProgressBar::new(total));
        bar.set_style(style(unit, total > 0));
        bar.set_message(label.to_string());
        if total == 0 {
            bar.enable_steady_tick(std::time::Duration::from_millis(120));
        }
        // The unit rides along for a restyle once a total is known.
        bar.set_prefix(unit.to_string());
        self.bars
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(id, (bar, label.to_string()));
    }

    fn update(&self, id: u64, done: u64, total: u64) {
        let bars = self.bars.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((bar, _)) = bars.get(&id) {
            if total > 0 && bar.length() != Some(total) {
                if bar.length() == Some(0) {
                    bar.disable_steady_tick();
                    bar.set_style(style(&bar.prefix(), true));
                }
                bar.set_length(total);
            }
            bar.set_position(done);
        }
    }

    fn note(&self, id: u64, note: &str) {
        let bars = self.bars.lock().unwrap_or_else(|e| e.into_inner());
        if let Some((bar, label)) = bars.get(&id) {
            bar.set_message(format!("{label}: {note}"));
        }
    }

    fn say(&self, line: &str) {
        if self.multi.is_hidden() || self.multi.println(line).is_err() {
            eprintln!("{line}");
        }
    }

    fn end(&self, id: u64) {
        let bar = self
            .bars
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .remove(&id);
        if let Some((bar, _)) = bar {
            bar.finish_and_clear();
            self.multi.remove(&bar);
        }
    }
}

/// Installs the bars for this process, unless `quiet`.
pub fn install(quiet: bool) {
    if !quiet {
        crate::progress::set_sink(Some(Arc::new(Bars::stderr())));
    }
}
