//! Progress of local commands (`synth`, `stage …`): one indicatif bar per stage on a terminal;
//! where stderr is not a terminal (CI logs, pipes), a log line when a stage starts, about every
//! tenth of its work, and when it ends, so logs stay readable.

use crate::stages::{Progress, ProgressCallback};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::collections::HashMap;
use std::io::IsTerminal;
use std::sync::{Arc, Mutex};

/// Bars keyed by what they count (a stage name, `synth`).
pub struct Bars {
    multi: Option<MultiProgress>,
    bars: Mutex<HashMap<String, ProgressBar>>,
    /// Without a terminal: the last tenth logged per key.
    logged: Mutex<HashMap<String, u64>>,
}

impl Default for Bars {
    fn default() -> Self {
        Bars::new()
    }
}

impl Bars {
    pub fn new() -> Bars {
        Bars {
            multi: std::io::stderr()
                .is_terminal()
                .then(|| MultiProgress::with_draw_target(ProgressDrawTarget::stderr())),
            bars: Mutex::new(HashMap::new()),
            logged: Mutex::new(HashMap::new()),
        }
    }

    /// Shows `done` of `total` for `key`, with a message.
    pub fn report(&self, key: &str, done: u64, total: u64, message: &str) {
        let Some(multi) = &self.multi else {
            let tenth = (done * 10).checked_div(total).unwrap_or(10);
            let mut logged = self.logged.lock().expect("not poisoned");
            if logged.get(key) != Some(&tenth) {
                logged.insert(key.to_string(), tenth);
                eprintln!("{key}: {done}/{total} {message}");
            }
            return;
        };
        let mut bars = self.bars.lock().expect("not poisoned");
        let bar = bars.entry(key.to_string()).or_insert_with(|| {
            let bar = multi.add(ProgressBar::new(total));
            bar.set_style(
                ProgressStyle::with_template(
                    "{prefix:>10} [{bar:30.cyan/blue}] {pos}/{len} {elapsed_precise} ETA {eta} {wide_msg}",
                )
                .expect("a valid template")
                .progress_chars("#>-"),
            );
            bar.set_prefix(key.to_string());
            bar
        });
        bar.set_length(total);
        bar.set_position(done);
        bar.set_message(message.to_string());
        if total > 0 && done >= total {
            bar.finish();
        }
    }

    /// A stage progress callback drawing on these bars.
    pub fn callback(self: &Arc<Self>) -> ProgressCallback {
        let bars = self.clone();
        Arc::new(move |p: &Progress| bars.report(p.stage.as_str(), p.done, p.total, &p.message))
    }
}
