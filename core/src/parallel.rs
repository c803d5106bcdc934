//! Work split over the machine's cores on scoped threads, its results in order.

/// The cores this process may use (1 where the system cannot say).
pub fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// `f(index, item)` for every item, on at most `threads` scoped threads that each take a
/// contiguous run of the items; the results come back in the items' order. A panic in `f`
/// resumes on the caller.
pub fn map_in_order<T: Sync, R: Send>(
    items: &[T],
    threads: usize,
    f: impl Fn(usize, &T) -> R + Sync,
) -> Vec<R> {
    let per = items.len().div_ceil(threads.max(1)).max(1);
    if items.len() <= per {
        return items.iter().enumerate().map(|(i, t)| f(i, t)).collect();
    }
    let f = &f;
    std::thread::scope(|scope| {
        let runs: Vec<_> = items
            .chunks(per)
            .enumerate()
            .map(|(k, run)| {
                scope.spawn(move || {
                    run.iter()
                        .enumerate()
                        .map(|(i, t)| f(k * per + i, t))
                        .collect::<Vec<R>>()
                })
            })
            .collect();
        runs.into_iter()
            .flat_map(|r| r.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_come_back_in_order_with_their_indices_on_any_thread_count() {
        let items: Vec<u64> = (0..23).map(|i| i * 7 % 11).collect();
        let want: Vec<(usize, u64)> = items.iter().enumerate().map(|(i, &v)| (i, v * v)).collect();
        for threads in [0, 1, 2, 3, 8, 40] {
            let got = map_in_order(&items, threads, |i, &v| (i, v * v));
            assert_eq!(got, want, "{threads} threads");
        }
        assert!(map_in_order(&[] as &[u8], 4, |_, &v| v).is_empty());
        // More than one thread really runs when asked for.
        let ids = map_in_order(&[(); 4], 2, |_, _| std::thread::current().id());
        assert_ne!(ids[0], ids[3]);
    }
}
