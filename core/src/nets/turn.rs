//! libtorch's random generator and its intra-op thread count belong to the process, not to a
//! thread: two trainings at once in one process (tests side by side, a library caller) would
//! draw each other's numbers and change each other's thread count, in whatever order they ran,
//! and a seed would no longer give its weights. A training takes its turn for its whole run.
//! The daemon trains one model at a time, so its trainings never wait.

use std::sync::{Mutex, MutexGuard};

static TURN: Mutex<()> = Mutex::new(());

/// Held while a training seeds and draws from libtorch's generator. Not re-entrant: a holder
/// must not start another training.
pub fn take_turn() -> MutexGuard<'static, ()> {
    // A training that panicked left nothing to repair: the next one seeds afresh.
    TURN.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// [`take_turn`], then libtorch's generator seeded with `seed`: a turn that draws from a seed of
/// its own from its first number.
pub fn seeded(seed: i64) -> MutexGuard<'static, ()> {
    let turn = take_turn();
    tch::manual_seed(seed);
    turn
}
