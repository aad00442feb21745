//! Row-block parallelism on the machine's cores (`std::thread::scope`, threads taking blocks
//! from a shared queue): work split into contiguous row blocks fixed by the data, not by the
//! number of threads, so every result is the same on every machine.

use std::ops::Range;

/// Rows per block below which rows are not split (thread start-up would dominate).
pub(crate) const MIN_BLOCK_ROWS: usize = 2048;

/// Row blocks of the products in `crate::sparse` (matrix-vector and matrix-matrix).
pub(crate) const PRODUCT_BLOCKS: usize = 8;

/// Non-zeros below which a matrix-vector product stays on one thread.
pub(crate) const MIN_PARALLEL_NNZ: usize = 1 << 18;

/// At most `max_blocks` and at most `n / MIN_BLOCK_ROWS` contiguous, non-empty row ranges of a
/// CSR pattern (`row_ptr`, `n` rows) with about equal non-zeros (one block for fewer than
/// `2 MIN_BLOCK_ROWS` rows, none for no rows): `bounds[k]..bounds[k + 1]` is block `k`.
pub(crate) fn row_blocks(row_ptr: &[usize], max_blocks: usize) -> Vec<usize> {
    let n = row_ptr.len().saturating_sub(1);
    let blocks = max_blocks.clamp(1, (n / MIN_BLOCK_ROWS).max(1));
    let nnz = row_ptr.last().copied().unwrap_or(0);
    let mut bounds = vec![0];
    for k in 1..blocks {
        let target = nnz * k / blocks;
        let row = row_ptr.partition_point(|&p| p < target).min(n);
        if row > bounds[bounds.len() - 1] && row < n {
            bounds.push(row);
        }
    }
    if n > 0 {
        bounds.push(n);
    }
    bounds
}

/// Threads for `blocks` blocks: the machine's cores, at most the blocks.
fn threads_for(blocks: usize) -> usize {
    static CORES: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    let cores = *CORES.get_or_init(|| std::thread::available_parallelism().map_or(1, |c| c.get()));
    cores.min(blocks).max(1)
}

/// Runs `work(item)` for every item on [`threads_for`] threads that take the next item from a
/// shared queue (this thread among them, so a thread that cannot be started only costs
/// parallelism). A panic in `work` is a bug and is re-raised here.
pub(crate) fn run_queue<I: Send>(items: Vec<I>, work: impl Fn(I) + Sync) {
    let threads = threads_for(items.len());
    if threads <= 1 {
        items.into_iter().for_each(work);
        return;
    }
    let queue = std::sync::Mutex::new(items.into_iter());
    let next = || queue.lock().unwrap_or_else(std::sync::PoisonError::into_inner).next();
    let drain = || {
        while let Some(item) = next() {
            work(item);
        }
    };
    std::thread::scope(|scope| {
        for _ in 1..threads {
            // On failure to start, the others drain the queue.
            let _ = std::thread::Builder::new().spawn_scoped(scope, drain);
        }
        drain();
    });
}

/// `f` of every block of `bounds` (`bounds[k]..bounds[k + 1]`), in block order, computed on the
/// machine's cores.
pub(crate) fn map_blocks<T: Send>(bounds: &[usize], f: impl Fn(Range<usize>) -> T + Sync) -> Vec<T> {
    let ranges: Vec<Range<usize>> = bounds.windows(2).map(|w| w[0]..w[1]).collect();
    let slots: Vec<std::sync::Mutex<Option<T>>> = ranges.iter().map(|_| std::sync::Mutex::new(None)).collect();
    run_queue(ranges.into_iter().enumerate().collect(), |(k, range)| {
        let value = f(range);
        *slots[k].lock().unwrap_or_else(std::sync::PoisonError::into_inner) = Some(value);
    });
    slots
        .into_iter()
        .filter_map(|s| s.into_inner().unwrap_or_else(std::sync::PoisonError::into_inner))
        .collect()
}

/// `f(block start, the block's rows of out)` for every block of `bounds` (which cover
/// `out`), on the machine's cores; each block writes only its own rows.
pub(crate) fn for_blocks(bounds: &[usize], out: &mut [f64], f: impl Fn(usize, &mut [f64]) + Sync) {
    let mut parts = Vec::with_capacity(bounds.len().saturating_sub(1));
    let mut rest = out;
    for w in bounds.windows(2) {
        let (head, tail) = rest.split_at_mut(w[1] - w[0]);
        parts.push((w[0], head));
        rest = tail;
    }
    run_queue(parts, |(start, part)| f(start, part));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_cover_the_rows_in_order_and_balance_non_zeros() {
        // 10,000 rows, the first half with 1 entry, the second with 3.
        let mut row_ptr = vec![0];
        for i in 0..10_000 {
            let last = row_ptr[row_ptr.len() - 1];
            row_ptr.push(last + if i < 5_000 { 1 } else { 3 });
        }
        let b = row_blocks(&row_ptr, 4);
        assert_eq!((b[0], b[b.len() - 1]), (0, 10_000));
        assert!(b.windows(2).all(|w| w[0] < w[1]));
        assert_eq!(b.len(), 5);
        // The first block holds half the rows with 1 entry each: about a quarter of 20,000.
        assert!((b[1] as i64 - 5_000).abs() <= 1, "{b:?}");
        // Small patterns stay whole; empty ones have no block.
        assert_eq!(row_blocks(&row_ptr[..101], 8), vec![0, 100]);
        assert_eq!(row_blocks(&[0], 8), vec![0]);
    }

    #[test]
    fn block_maps_are_in_block_order_and_writes_stay_in_their_block() {
        let bounds = [0, 3, 7, 7, 12];
        let sums = map_blocks(&bounds, |r| r.sum::<usize>());
        assert_eq!(sums, vec![3, 3 + 4 + 5 + 6, 0, 7 + 8 + 9 + 10 + 11]);
        let mut out = vec![0.0; 12];
        for_blocks(&bounds, &mut out, |start, part| {
            part.iter_mut().enumerate().for_each(|(i, v)| *v = (start + i) as f64);
        });
        assert_eq!(out, (0..12).map(|i| i as f64).collect::<Vec<_>>());
    }
}
