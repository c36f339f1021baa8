//! What the batch commands (`score`, `phenotype`) share between the files on disk and the
//! engine: a decode pool (one thread per core, a bounded queue), the decoded frames taken
//! `--batch` at a time so each model runs once per batch, and the progress bar.

use std::io::IsTerminal;
use std::thread::Scope;

use crossbeam_channel::{Receiver, Sender};
use cutpose_core::frame::Frame;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// A decoded frame with what the command keeps of it (`M`), or why it could not be read.
pub type Decoded<M> = (M, Result<Frame, String>);

/// One decoder per core.
pub fn decoders() -> usize {
    std::thread::available_parallelism().map_or(2, |n| n.get())
}

/// The queue batches take decoded frames from: room for two batches per lane, so the
/// decoders stay a batch ahead of the engine without holding the whole run in memory.
pub fn decoded_queue<M>(batch: usize, lanes: usize) -> (Sender<Decoded<M>>, Receiver<Decoded<M>>) {
    crossbeam_channel::bounded(batch.max(1) * 2 * lanes.max(1))
}

/// `items` as a closed work queue, taken in order by [`spawn_decoders`].
pub fn work_queue<T>(items: impl IntoIterator<Item = T>) -> Receiver<T> {
    let (tx, rx) = crossbeam_channel::unbounded();
    for item in items {
        // The receiver is alive: it is returned below.
        let _ = tx.send(item);
    }
    rx
}

/// Starts `decoders` threads in `scope`, each taking items from `work` and sending their
/// `decode` to `tx`, until `work` is empty and closed or `tx`'s receiver has gone.
pub fn spawn_decoders<'s, T, M, F>(
    scope: &'s Scope<'s, '_>,
    work: Receiver<T>,
    decoders: usize,
    tx: Sender<Decoded<M>>,
    decode: F,
) where
    T: Send + 's,
    M: Send + 's,
    F: Fn(T) -> Decoded<M> + Clone + Send + 's,
{
    for _ in 0..decoders.max(1) {
        let (tx, work, decode) = (tx.clone(), work.clone(), decode.clone());
        scope.spawn(move || {
            for item in work {
                if tx.send(decode(item)).is_err() {
                    break;
                }
            }
        });
    }
}

/// Takes the decoded frames of `rx` `batch` at a time (fewer at the end), runs `infer`
/// once over each batch's frames, and hands every item, in arrival order, to `each` with
/// its frame and its result (`None` when `infer` returned fewer), or with its decode error.
pub fn for_each_batch<M, R>(
    rx: Receiver<Decoded<M>>,
    batch: usize,
    mut infer: impl FnMut(&[&Frame]) -> anyhow::Result<Vec<R>>,
    mut each: impl FnMut(M, Result<(Frame, Option<R>), String>) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let batch = batch.max(1);
    loop {
        let pending = take_batch(&rx, batch);
        if pending.is_empty() {
            return Ok(());
        }
        for (meta, item) in infer_batch(pending, &mut infer)? {
            each(meta, item)?;
        }
    }
}

/// One item of a batch after inference: its frame and its result (`None` when `infer`
/// returned fewer), or its decode error.
type Inferred<M, R> = (M, Result<(Frame, Option<R>), String>);

/// Runs `infer` once over the decoded frames of `pending` (not at all when none decoded)
/// and pairs every item, in order, with its result.
fn infer_batch<M, R>(
    pending: Vec<Decoded<M>>,
    infer: impl FnOnce(&[&Frame]) -> anyhow::Result<Vec<R>>,
) -> anyhow::Result<Vec<Inferred<M, R>>> {
    let ok: Vec<&Frame> = pending.iter().filter_map(|(_, f)| f.as_ref().ok()).collect();
    let mut results = if ok.is_empty() { Vec::new() } else { infer(&ok)? }.into_iter();
    Ok(pending.into_iter().map(|(meta, frame)| (meta, frame.map(|f| (f, results.next())))).collect())
}

/// What a lane of [`for_each_batch_in_lanes`] hands back: one item, or the error that
/// stopped it.
enum LaneOut<M, R> {
    Item(M, Result<(Frame, Option<R>), String>),
    Failed(anyhow::Error),
}

/// Takes up to `batch` items of `rx`, waiting for each; empty once `rx` is empty and closed.
fn take_batch<M>(rx: &Receiver<Decoded<M>>, batch: usize) -> Vec<Decoded<M>> {
    let mut pending = Vec::with_capacity(batch);
    while pending.len() < batch {
        match rx.recv() {
            Ok(item) => pending.push(item),
            Err(_) => break,
        }
    }
    pending
}

/// [`for_each_batch`] with `lanes` batches in flight side by side: each lane (a thread)
/// takes the next `batch` decoded frames and runs `infer` on them, so that an engine with a
/// session per core runs several batches at once instead of one batch after another; `each`
/// runs on the calling thread, in the order the batches finish (items of one batch in
/// arrival order). One lane is [`for_each_batch`].
pub fn for_each_batch_in_lanes<M, R>(
    rx: Receiver<Decoded<M>>,
    batch: usize,
    lanes: usize,
    infer: impl Fn(&[&Frame]) -> anyhow::Result<Vec<R>> + Sync,
    mut each: impl FnMut(M, Result<(Frame, Option<R>), String>) -> anyhow::Result<()>,
) -> anyhow::Result<()>
where
    M: Send,
    R: Send,
{
    let (batch, lanes) = (batch.max(1), lanes.max(1));
    if lanes == 1 {
        return for_each_batch(rx, batch, infer, each);
    }
    std::thread::scope(|scope| {
        let (out_tx, out_rx) = crossbeam_channel::bounded::<LaneOut<M, R>>(batch * lanes);
        for _ in 0..lanes {
            let (rx, out_tx, infer) = (rx.clone(), out_tx.clone(), &infer);
            scope.spawn(move || {
                loop {
                    let pending = take_batch(&rx, batch);
                    if pending.is_empty() {
                        return;
                    }
                    let items = match infer_batch(pending, infer) {
                        Ok(items) => items,
                        Err(e) => {
                            let _ = out_tx.send(LaneOut::Failed(e));
                            return;
                        }
                    };
                    for (meta, item) in items {
                        if out_tx.send(LaneOut::Item(meta, item)).is_err() {
                            return; // the caller has stopped
                        }
                    }
                }
            });
        }
        // The lanes hold the only senders and receivers now: the loop below ends when every
        // lane has, and a lane stops (dropping its receiver, which stops the decoders)
        // when the caller has gone.
        drop((out_tx, rx));
        for out in out_rx {
            match out {
                LaneOut::Item(meta, item) => each(meta, item)?,
                LaneOut::Failed(e) => return Err(e),
            }
        }
        Ok(())
    })
}

/// A progress bar of `len` items drawn on stderr when stdout is a terminal (hidden
/// otherwise, so logs and pipes stay clean), `{prefix}` first when `prefix` is given.
pub fn progress_bar(len: usize, prefix: Option<&str>) -> ProgressBar {
    let target = if std::io::stdout().is_terminal() {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::hidden()
    };
    let bar = ProgressBar::with_draw_target(Some(len as u64), target);
    let template = match prefix {
        Some(_) => "{prefix} {bar:40} {pos}/{len} {per_sec} ETA {eta}",
        None => "{bar:40} {pos}/{len} {per_sec} ETA {eta} {msg}",
    };
    bar.set_style(ProgressStyle::with_template(template).unwrap_or_else(|_| ProgressStyle::default_bar()));
    if let Some(p) = prefix {
        bar.set_prefix(p.to_string());
    }
    bar
}

/// Prints `line` above `bar`, or on stderr when the bar is hidden.
pub fn say(bar: &ProgressBar, line: String) {
    if bar.is_hidden() {
        eprintln!("{line}");
    } else {
        bar.println(line);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn frame(width: u32) -> Frame {
        crate::input::frame(image::RgbImage::new(width, 2), None, None).unwrap()
    }

    #[test]
    fn batches_take_every_item_in_order_and_skip_failed_frames_in_infer() {
        let (tx, rx) = decoded_queue::<u32>(2, 1);
        std::thread::scope(|scope| {
            spawn_decoders(scope, work_queue(1..=5u32), 1, tx, |i| {
                (i, if i == 3 { Err(format!("bad {i}")) } else { Ok(frame(i)) })
            });
            let mut batches = Vec::new();
            let mut seen = Vec::new();
            for_each_batch(
                rx,
                2,
                |frames| {
                    batches.push(frames.iter().map(|f| f.width()).collect::<Vec<_>>());
                    // One result short: the last frame of a batch gets `None`.
                    Ok(frames.iter().skip(1).map(|f| f.width() * 10).collect())
                },
                |i, item| {
                    seen.push((i, item.map(|(f, r)| (f.width(), r))));
                    Ok(())
                },
            )
            .unwrap();
            assert_eq!(batches, vec![vec![1, 2], vec![4], vec![5]]);
            assert_eq!(
                seen,
                vec![
                    (1, Ok((1, Some(20)))),
                    (2, Ok((2, None))),
                    (3, Err("bad 3".to_string())),
                    (4, Ok((4, None))),
                    (5, Ok((5, None))),
                ]
            );
        });
    }

    #[test]
    fn lanes_run_batches_side_by_side_and_keep_each_result_with_its_frame() {
        let (tx, rx) = decoded_queue::<u32>(2, 2);
        // The first batch to reach `infer` waits for a second one to enter: only lanes side
        // by side get past it (a generous deadline turns a wrong answer into a failure
        // instead of a hang).
        use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering::SeqCst};
        let (entered, overlapped) = (AtomicUsize::new(0), AtomicBool::new(false));
        let mut seen = Vec::new();
        std::thread::scope(|scope| {
            spawn_decoders(scope, work_queue(1..=9u32), 2, tx, |i| {
                (i, if i == 3 { Err(format!("bad {i}")) } else { Ok(frame(i)) })
            });
            for_each_batch_in_lanes(
                rx,
                2,
                2,
                |frames| {
                    if entered.fetch_add(1, SeqCst) == 0 {
                        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
                        while entered.load(SeqCst) < 2 && std::time::Instant::now() < deadline {
                            std::thread::sleep(std::time::Duration::from_millis(1));
                        }
                        overlapped.store(entered.load(SeqCst) >= 2, SeqCst);
                    }
                    Ok(frames.iter().map(|f| f.width() * 10).collect())
                },
                |i, item| {
                    seen.push((i, item.map(|(f, r)| (f.width(), r))));
                    Ok(())
                },
            )
            .unwrap();
        });
        assert!(overlapped.into_inner(), "no two batches were in infer at once");
        seen.sort_by_key(|(i, _)| *i);
        let want: Vec<_> = (1..=9u32)
            .map(|i| (i, if i == 3 { Err(format!("bad {i}")) } else { Ok((i, Some(i * 10))) }))
            .collect();
        assert_eq!(seen, want);
    }

    #[test]
    fn a_failing_lane_stops_the_run_with_its_error() {
        let (tx, rx) = decoded_queue::<u32>(1, 2);
        let result = std::thread::scope(|scope| {
            spawn_decoders(scope, work_queue(1..=20u32), 1, tx, |i| (i, Ok(frame(i))));
            for_each_batch_in_lanes(
                rx,
                1,
                2,
                |frames| if frames[0].width() == 5 { anyhow::bail!("engine failed") } else { Ok(vec![0u32]) },
                |_, _| Ok(()),
            )
        });
        assert_eq!(result.unwrap_err().to_string(), "engine failed");
    }
}
