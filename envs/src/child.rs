//! Child processes that die with fame. The programs fame starts (the Python interpreter for the Minari
//! writer and reader, the Ray driver, the gymnasium probe) are made through [`child_command`], so that a
//! `kill -9` of fame never leaves a child running with no parent, holding no lock and still writing into
//! an output the next writer then trips over. (The one exception is fame-evaluators' one-second probe for
//! ONNX Runtime's library: that crate depends on no other.)
//!
//! On Linux the child asks the kernel for `SIGKILL` when its parent dies (`prctl(PR_SET_PDEATHSIG)`), set
//! between fork and exec; if the parent is already gone by then, the child does not start (the spawn fails
//! with `ESRCH`, "no such process"). The signal
//! follows the *thread* that spawned the child, so spawn from a thread that lives until the child has
//! been waited on (every caller in fame spawns and waits in one call). Elsewhere the command is a plain
//! one.

use std::ffi::OsStr;
use std::process::Command;

/// A [`Command`] for `program` whose process is killed when this one dies (Linux).
pub fn child_command(program: impl AsRef<OsStr>) -> Command {
    #[allow(unused_mut)]
    let mut command = Command::new(program);
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        extern "C" {
            fn prctl(option: i32, ...) -> i32;
            fn getpid() -> i32;
            fn getppid() -> i32;
        }
        const PR_SET_PDEATHSIG: i32 = 1;
        const SIGKILL: std::os::raw::c_ulong = 9;
        const ESRCH: i32 = 3;
        // SAFETY: getpid has no preconditions.
        let parent = unsafe { getpid() };
        // SAFETY: between fork and exec the closure calls only prctl and getppid, which are
        // async-signal-safe system calls, and allocates nothing (its errors are raw OS codes).
        unsafe {
            command.pre_exec(move || {
                if prctl(PR_SET_PDEATHSIG, SIGKILL) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // The parent died before the request took effect: do not start an orphan.
                if getppid() != parent {
                    return Err(std::io::Error::from_raw_os_error(ESRCH));
                }
                Ok(())
            });
        }
    }
    command
}

#[cfg(all(test, target_os = "linux"))]
mod tests {
    use std::os::unix::process::ExitStatusExt;

    use super::child_command;

    /// A child whose spawning thread ends is killed at once (the signal a `kill -9` of fame's main
    /// thread sends too); the same command from `Command::new` would sleep on for its 30 seconds.
    #[test]
    fn a_child_dies_with_the_thread_that_started_it() {
        let child = std::thread::spawn(|| child_command("sleep").arg("30").spawn().expect("sleep runs")).join().unwrap();
        let started = std::time::Instant::now();
        let mut child = child;
        let status = child.wait().unwrap();
        assert_eq!(status.signal(), Some(9), "{status:?}");
        assert!(started.elapsed().as_secs() < 5, "killed when its thread ended, not after its sleep");
    }
}
