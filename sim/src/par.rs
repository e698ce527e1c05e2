//! Order-preserving parallel map, and parallel in-place jobs, on scoped threads.
//!
//! Jobs are handed out dynamically, but results are returned in input order (or written to each job's own
//! item) and each job must be a pure function of its input, so the output never depends on which thread ran
//! what.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, PoisonError};

/// Applies `f` to every item on up to `threads` threads; results in input order.
pub fn map<T: Sync, R: Send>(items: &[T], threads: usize, f: impl Fn(usize, &T) -> R + Sync) -> Vec<R> {
    let threads = threads.max(1).min(items.len().max(1));
    if threads == 1 {
        return items.iter().enumerate().map(|(i, x)| f(i, x)).collect();
    }
    let next = AtomicUsize::new(0);
    let mut parts: Vec<Vec<(usize, R)>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| {
                    let mut out = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        if i >= items.len() {
                            break;
                        }
                        out.push((i, f(i, &items[i])));
                    }
                    out
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| match h.join() {
                Ok(v) => v,
                Err(p) => std::panic::resume_unwind(p),
            })
            .collect()
    });
    let mut slots: Vec<Option<R>> = (0..items.len()).map(|_| None).collect();
    for part in parts.drain(..) {
        for (i, r) in part {
            slots[i] = Some(r);
        }
    }
    slots.into_iter().map(|r| r.expect("every job ran once")).collect()
}

/// Applies `f` to every item, mutably, on up to `threads` threads: for jobs that fill disjoint parts of one
/// output (the bands of an image) in place. Items are handed out dynamically; each job must depend only on
/// its item and index, so the output never depends on which thread ran what.
pub fn for_each_mut<T: Send>(items: &mut [T], threads: usize, f: impl Fn(usize, &mut T) + Sync) {
    let threads = threads.max(1).min(items.len().max(1));
    if threads == 1 {
        items.iter_mut().enumerate().for_each(|(i, x)| f(i, x));
        return;
    }
    let queue = Mutex::new(items.iter_mut().enumerate());
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                loop {
                    // A job that panicked poisons the lock; the scope re-raises that panic once all threads end.
                    let next = queue.lock().unwrap_or_else(PoisonError::into_inner).next();
                    let Some((i, x)) = next else { break };
                    f(i, x);
                }
            });
        }
    });
}

#[cfg(test)]
mod tests {
    #[test]
    fn keeps_order() {
        let v: Vec<usize> = (0..100).collect();
        let out = super::map(&v, 3, |i, x| {
            assert_eq!(i, *x);
            x * x
        });
        assert_eq!(out, v.iter().map(|x| x * x).collect::<Vec<_>>());
    }

    #[test]
    fn fills_every_item_in_place() {
        for threads in [1, 3] {
            let mut v = vec![0usize; 100];
            let mut chunks: Vec<&mut [usize]> = v.chunks_mut(7).collect();
            super::for_each_mut(&mut chunks, threads, |i, c| c.iter_mut().for_each(|x| *x = i + 1));
            assert!(v.iter().enumerate().all(|(k, &x)| x == k / 7 + 1), "{threads} threads: {v:?}");
        }
    }
}
