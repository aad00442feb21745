//! `configure_software_threads` (its own test binary with a single test: it changes the process's
//! environment, which no other thread may read meanwhile).

use glatt_gpu::context::{SOFTWARE_THREADS_PER_CORE, SOFTWARE_THREADS_VAR};
use glatt_gpu::{configure_software_threads, software_threads};

#[test]
fn sets_two_threads_per_core_only_where_unset() {
    let cores = std::thread::available_parallelism().map_or(1, |c| c.get());
    let default = SOFTWARE_THREADS_PER_CORE * cores;

    std::env::remove_var(SOFTWARE_THREADS_VAR);
    assert_eq!(software_threads(), None);
    assert_eq!(configure_software_threads(), Some(default));
    assert_eq!(std::env::var(SOFTWARE_THREADS_VAR).ok(), Some(default.to_string()));

    // An empty value counts as unset.
    std::env::set_var(SOFTWARE_THREADS_VAR, "");
    assert_eq!(configure_software_threads(), Some(default));

    // The user's choice stays, a number or not.
    std::env::set_var(SOFTWARE_THREADS_VAR, "3");
    assert_eq!(configure_software_threads(), Some(3));
    assert_eq!(std::env::var(SOFTWARE_THREADS_VAR).ok().as_deref(), Some("3"));
    std::env::set_var(SOFTWARE_THREADS_VAR, "many");
    assert_eq!(configure_software_threads(), None);
    assert_eq!(std::env::var(SOFTWARE_THREADS_VAR).ok().as_deref(), Some("many"));
}
