//! The worker pool of the models' parallel loops (and of florarch's, which re-exports it): a
//! fixed number of scoped threads taking items in turn, so a run's results do not depend on
//! the thread count.

/// `f(0..n)` on up to `threads` threads, results in index order.
pub fn parallel<R: Send>(n: usize, threads: usize, f: impl Fn(usize) -> R + Sync) -> Vec<R> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut out: Vec<(usize, R)> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..threads.clamp(1, n.max(1)))
            .map(|_| {
                s.spawn(|| {
                    let mut done = vec![];
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        if i >= n {
                            return done;
                        }
                        done.push((i, f(i)));
                    }
                })
            })
            .collect();
        workers
            .into_iter()
            .flat_map(|h| h.join().expect("a worker thread panicked"))
            .collect()
    });
    out.sort_by_key(|(i, _)| *i);
    out.into_iter().map(|(_, r)| r).collect()
}

/// `f(start, chunk)` over `data` cut into one contiguous chunk per thread (up to
/// `threads`), each a multiple of `align` elements long (a grid's rows) but the last,
/// `start` the index of the chunk's first element: the pool's form for work that fills one
/// large output in place.
pub fn parallel_chunks_mut<T: Send>(
    data: &mut [T],
    threads: usize,
    align: usize,
    f: impl Fn(usize, &mut [T]) + Sync,
) {
    if data.is_empty() {
        return;
    }
    let align = align.max(1);
    let chunk = data.len().div_ceil(threads.max(1)).div_ceil(align) * align;
    std::thread::scope(|s| {
        for (k, part) in data.chunks_mut(chunk).enumerate() {
            let f = &f;
            s.spawn(move || f(k * chunk, part));
        }
    });
}

/// The machine's cores (2 when it cannot tell): the one default of every worker count.
pub fn cores() -> usize {
    std::thread::available_parallelism().map_or(2, |n| n.get())
}
