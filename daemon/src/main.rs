fn main() -> std::process::ExitCode {
    audio2rig_daemon::cli::main()
}
