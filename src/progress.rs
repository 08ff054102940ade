//! Progress of long work: the library reports, a front end draws.
//!
//! A stage that runs longer than a moment opens a [`Task`] with a label, a unit ("bands",
//! "frames", "planes", "views", "cases" …) and a total, and advances it as units finish. The
//! task goes to the process-wide [`Sink`] installed with [`set_sink`]: the CLI installs one that
//! draws a bar on a terminal (units done and total, rate, time left), Python may install a
//! callback, and without a sink a task costs an atomic add. Tasks nest (the demo opens one for
//! its stages, and each stage its own) and may be advanced from many threads.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, RwLock};

/// Receives the tasks of the library; implemented by a front end (the CLI's bar, Python's
/// callback). Calls may come from any thread.
pub trait Sink: Send + Sync {
    /// A task `id` began: `label` says what runs, `unit` what it counts, `total` how many
    /// (0 when not known yet).
    fn begin(&self, id: u64, label: &str, unit: &str, total: u64);
    /// Task `id` has `done` of `total` units finished.
    fn update(&self, id: u64, done: u64, total: u64);
    /// Task `id` ended (finished, failed or interrupted).
    fn end(&self, id: u64);
    /// Task `id` is at the step `note` names (a plane, a view, a case); optional.
    fn note(&self, _id: u64, _note: &str) {}
    /// Prints a line of the command's log on stderr, above any bars.
    fn say(&self, line: &str) {
        eprintln!("{line}");
    }
}

static SINK: RwLock<Option<Arc<dyn Sink>>> = RwLock::new(None);
static NEXT_ID: AtomicU64 = AtomicU64::new(1);

/// Installs the process-wide sink (or none), for the tasks opened from now on.
pub fn set_sink(sink: Option<Arc<dyn Sink>>) {
    *SINK.write().unwrap_or_else(|e| e.into_inner()) = sink;
}

fn sink() -> Option<Arc<dyn Sink>> {
    SINK.read().unwrap_or_else(|e| e.into_inner()).clone()
}

/// Prints a line of a command's log on stderr, through the sink (above its bars) where one is
/// installed.
pub fn say(line: &str) {
    match sink() {
        Some(s) => s.say(line),
        None => eprintln!("{line}"),
    }
}

/// One piece of long work, reported to the sink from [`Task::new`] until it is dropped.
pub struct Task {
    id: u64,
    done: AtomicU64,
    total: AtomicU64,
    steps: AtomicU64,
    sink: Option<Arc<dyn Sink>>,
}

impl Task {
    /// Opens a task of `total` units (0 when not known yet) named `label`, counting `unit`.
    pub fn new(label: &str, unit: &str, total: u64) -> Task {
        let sink = sink();
        let id = NEXT_ID.fetch_add(1, Ordering::Relaxed);
        if let Some(s) = &sink {
            s.begin(id, label, unit, total);
        }
        Task {
            id,
            done: AtomicU64::new(0),
            total: AtomicU64::new(total),
            steps: AtomicU64::new(0),
            sink,
        }
    }

    /// `n` more units are done.
    pub fn inc(&self, n: u64) {
        let done = self.done.fetch_add(n, Ordering::Relaxed) + n;
        if let Some(s) = &self.sink {
            s.update(self.id, done, self.total.load(Ordering::Relaxed));
        }
    }

    /// `done` of `total` units are done (for work that reports its own counts).
    pub fn set(&self, done: u64, total: u64) {
        self.done.store(done, Ordering::Relaxed);
        self.total.store(total, Ordering::Relaxed);
        if let Some(s) = &self.sink {
            s.update(self.id, done, total);
        }
    }

    /// Begins the next unit, named `note`: the units begun before it count as done.
    pub fn step(&self, note: &str) {
        let begun = self.steps.fetch_add(1, Ordering::Relaxed);
        self.set(begun, self.total.load(Ordering::Relaxed));
        self.note(note);
    }

    /// Names the step the task is at ("calibration plane 30 mm").
    pub fn note(&self, note: &str) {
        if let Some(s) = &self.sink {
            s.note(self.id, note);
        }
    }

    /// The units done so far.
    pub fn done(&self) -> u64 {
        self.done.load(Ordering::Relaxed)
    }
}

impl Drop for Task {
    fn drop(&mut self) {
        if let Some(s) = &self.sink {
            s.end(self.id);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    /// Every call, with its task id (other tests of this binary may report at the same time).
    #[derive(Default)]
    struct Record(Mutex<Vec<(u64, String)>>);

    impl Sink for Record {
        fn begin(&self, id: u64, label: &str, unit: &str, total: u64) {
            let line = format!("begin {label} {total} {unit}");
            self.0.lock().unwrap().push((id, line));
        }
        fn update(&self, id: u64, done: u64, total: u64) {
            self.0.lock().unwrap().push((id, format!("{done}/{total}")));
        }
        fn end(&self, id: u64) {
            self.0.lock().unwrap().push((id, "end".into()));
        }
    }

    #[test]
    fn a_task_reports_begin_counts_and_end_to_the_sink() {
        let rec = Arc::new(Record::default());
        set_sink(Some(rec.clone()));
        let id = {
            let t = Task::new("decoding", "bands", 3);
            t.inc(1);
            t.inc(2);
            t.set(3, 4);
            assert_eq!(t.done(), 3);
            t.id
        };
        set_sink(None);
        // Without a sink, tasks report nowhere.
        Task::new("unseen", "frames", 1).inc(1);
        let log: Vec<String> = rec
            .0
            .lock()
            .unwrap()
            .iter()
            .filter(|(i, _)| *i == id)
            .map(|(_, l)| l.clone())
            .collect();
        assert_eq!(log, ["begin decoding 3 bands", "1/3", "3/3", "3/4", "end"]);
    }
}
