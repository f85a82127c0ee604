//! The demonstrators' worker pool: one worker per rayon thread, each taking the next job in
//! order, their results handed to the caller as they arrive.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;

use anyhow::{Context, Result};
use obstadiff_sim::SimConfig;
use obstadiff_sim::collection::{Job, Recorded};
use obstadiff_sim::expert::{DemoParams, ExpertError};

/// Records every job of `todo` (demonstrator seed `seed`) and gives each result with its
/// index to `arrived`, in the order they finish; stops when `arrived` returns `Ok(true)`
/// (all done) or an error, which it returns.
pub(super) fn record_all(
    todo: &[Job],
    sim: &SimConfig,
    seed: u64,
    params: &DemoParams,
    mut arrived: impl FnMut(usize, Result<Recorded, ExpertError>) -> Result<bool>,
) -> Result<()> {
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let (tx, rx) = mpsc::channel::<(usize, Result<Recorded, ExpertError>)>();
    // The demonstrators run in a pool of their own: the writer's codecs run on rayon's
    // global pool from this thread, and while the demonstrators' loops held the global
    // pool's threads every append waited for the whole collection (nothing reached the disk
    // before the end, and every recorded demonstration waited in memory: 2 GB for the
    // quick preset).
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(rayon::current_num_threads())
        .build()
        .context("starting the demonstrators' threads")?;
    std::thread::scope(|scope| -> Result<()> {
        let (next, stop, pool) = (&next, &stop, &pool);
        scope.spawn(move || {
            pool.scope(|s| {
                for _ in 0..pool.current_num_threads() {
                    let tx = tx.clone();
                    s.spawn(move |_| {
                        loop {
                            if stop.load(Ordering::Relaxed) {
                                break;
                            }
                            let j = next.fetch_add(1, Ordering::Relaxed);
                            let Some(job) = todo.get(j) else { break };
                            if tx.send((j, job.record(sim, seed, params))).is_err() {
                                break;
                            }
                        }
                    });
                }
            });
        });
        let result = (|| -> Result<()> {
            for (j, recorded) in rx.iter() {
                if arrived(j, recorded)? {
                    break;
                }
            }
            Ok(())
        })();
        stop.store(true, Ordering::Relaxed);
        result
    })
}
