// `sqlx::migrate!` embeds the SQL at compile time; rebuild when a migration changes or is added.
fn main() {
    println!("cargo:rerun-if-changed=../migrations");
}
