//! Injected model faults, for the tests that check what a user sees when a
//! model worker panics or hangs in a real server. Compiled only with the
//! `fault-injection` feature, which only the workspace's tests turn on (a
//! dev-dependency feature of the root package): a release build of
//! `wysiwyd` has none of this.
//!
//! `WYSIWYD_FAULTS` lists faults, comma-separated, each `<model>:<kind>@<n>`:
//! the `n`-th batch (1-based, counted per model from process start, warm-up
//! batches not included) of `ifst` or `mdcnet` does `panic`, `hang`
//! (sleeps for an hour: a stuck ONNX Runtime call, as far as the batcher
//! can tell) or `sleep=<ms>` (a slow batch, then computes). `frustum`
//! counts frames entering the frustum stage instead (a slow CPU stage).
//! `<model>:<kind>@<n>+` applies to the `n`-th batch and every later one.

use std::collections::HashMap;
use std::sync::{Mutex, OnceLock};
use std::time::Duration;

/// The environment variable read once, at the first batch.
pub const FAULTS_ENV: &str = "WYSIWYD_FAULTS";

const HANG: Duration = Duration::from_secs(3600);

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Panic,
    Hang,
    Sleep(Duration),
}

#[derive(Clone, Debug, PartialEq, Eq)]
struct Fault {
    model: String,
    kind: Kind,
    batch: u64,
    and_later: bool,
}

fn parse(spec: &str) -> Vec<Fault> {
    spec.split(',')
        .filter_map(|one| {
            let (model, rest) = one.trim().split_once(':')?;
            let (kind, n) = rest.split_once('@')?;
            let kind = match kind.split_once('=') {
                None if kind == "panic" => Kind::Panic,
                None if kind == "hang" => Kind::Hang,
                Some(("sleep", ms)) => Kind::Sleep(Duration::from_millis(ms.parse().ok()?)),
                _ => return None,
            };
            let (n, and_later) = n.strip_suffix('+').map_or((n, false), |n| (n, true));
            Some(Fault { model: model.to_string(), kind, batch: n.parse().ok()?, and_later })
        })
        .collect()
}

fn faults() -> &'static [Fault] {
    static FAULTS: OnceLock<Vec<Fault>> = OnceLock::new();
    FAULTS.get_or_init(|| std::env::var(FAULTS_ENV).map(|s| parse(&s)).unwrap_or_default())
}

/// Counts `model`'s batch and does the fault planned for it, if any.
pub fn before_batch(model: &str) {
    let faults = faults();
    if faults.is_empty() {
        return;
    }
    static COUNTS: OnceLock<Mutex<HashMap<String, u64>>> = OnceLock::new();
    let n = {
        let mut counts = COUNTS.get_or_init(Mutex::default).lock().unwrap_or_else(|p| p.into_inner());
        let n = counts.entry(model.to_string()).or_insert(0);
        *n += 1;
        *n
    };
    let planned = faults.iter().find(|f| f.model == model && (f.batch == n || (f.and_later && n > f.batch)));
    match planned.map(|f| f.kind) {
        Some(Kind::Panic) => panic!("injected fault: {model} batch {n} panics"),
        Some(Kind::Hang) => {
            tracing::warn!(model, batch = n, "injected fault: this batch hangs");
            std::thread::sleep(HANG);
        }
        Some(Kind::Sleep(d)) => {
            tracing::warn!(model, batch = n, ?d, "injected fault: this batch is slow");
            std::thread::sleep(d);
        }
        None => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_fault_lists() {
        let got = parse("ifst:panic@3, mdcnet:hang@1+,bad,ifst:melt@2,ifst:hang@x,frustum:sleep=250@2+,ifst:sleep=x@1");
        assert_eq!(
            got,
            vec![
                Fault { model: "ifst".into(), kind: Kind::Panic, batch: 3, and_later: false },
                Fault { model: "mdcnet".into(), kind: Kind::Hang, batch: 1, and_later: true },
                Fault {
                    model: "frustum".into(),
                    kind: Kind::Sleep(Duration::from_millis(250)),
                    batch: 2,
                    and_later: true
                },
            ]
        );
    }
}
