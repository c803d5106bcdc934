//! OpenMP's wait policy for the commands that run the networks.

/// libgomp (libtorch's OpenMP) spins its idle threads by default; on a shared 2-core machine
/// spinning threads slow training by 10-20x (measured: an AudioNet step 140 ms passive against
/// 3-5 s spinning). The wait policy is read when libgomp loads, before `main`, so the process
/// re-executes itself once with `OMP_WAIT_POLICY=PASSIVE` unless the variable is already set.
pub fn passive() {
    #[cfg(unix)]
    if std::env::var_os("OMP_WAIT_POLICY").is_none()
        && let Ok(exe) = std::env::current_exe()
    {
        use std::os::unix::process::CommandExt;
        let err = std::process::Command::new(exe)
            .args(std::env::args_os().skip(1))
            .env("OMP_WAIT_POLICY", "PASSIVE")
            .exec();
        tracing::warn!(error = %err, "could not re-execute with OMP_WAIT_POLICY=PASSIVE");
    }
}
