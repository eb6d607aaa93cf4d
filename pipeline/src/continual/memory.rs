//! A run's large buffers (replay, rollout, FAME's meta buffer), sized against the machine's memory before any is allocated:
//! a mistyped capacity is refused with the bytes it asks for, instead of aborting the process on an
//! allocation it cannot get.

use fame_storage::Spaces;
use fame_trainers::LearnerSettings;

use crate::{PipelineError, Result};

/// The memory the kernel says can be given to a new process without swapping (`MemAvailable` of
/// `/proc/meminfo`, in bytes); None where there is no such file.
pub fn available_bytes() -> Option<u128> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u128 = line.trim_start_matches("MemAvailable:").trim().trim_end_matches("kB").trim().parse().ok()?;
    Some(kib * 1024)
}

/// A byte count with thousands separators (`1,409,000,000,000`).
fn grouped(n: u128) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// Refuses a run whose buffers (the learner's, and the method's own `method_buffers`) need more than
/// `available` bytes (or more than one allocation can hold), naming each buffer, its setting and its size.
pub fn check_buffers(settings: &LearnerSettings, method_buffers: &[(String, u128)], spaces: &Spaces, available: Option<u128>) -> Result<()> {
    let images = spaces.observation.is_bytes();
    let mut buffers: Vec<(String, u128)> = settings.buffers(spaces.observation.len(), spaces.action_outputs(), images).into_iter().map(|(n, b)| (n.to_string(), b)).collect();
    buffers.extend(method_buffers.iter().cloned());
    let total: u128 = buffers.iter().map(|(_, b)| b).sum();
    let limit = available.unwrap_or(isize::MAX as u128).min(isize::MAX as u128);
    if total <= limit {
        return Ok(());
    }
    let list: Vec<String> = buffers.iter().map(|(name, b)| format!("{name}: {} bytes", grouped(*b))).collect();
    let have = match available {
        Some(a) => format!("this machine has {} bytes available (MemAvailable)", grouped(a)),
        None => "more than one allocation can hold".to_string(),
    };
    Err(PipelineError::Config(format!(
        "the run's buffers ({} learner) need {} bytes ({}), and {have}: lower the setting",
        settings.name(),
        grouped(total),
        list.join("; ")
    )))
}

#[cfg(test)]
mod tests {
    use super::*;
    use fame_storage::{Dtype, Space};

    #[test]
    fn a_replay_too_large_for_the_machine_is_refused_with_its_bytes() {
        let spaces = Spaces {
            observation: Space::Box { shape: vec![10, 10, 7], dtype: Dtype::Bool, low: 0.into(), high: 1.into() },
            action: Space::Discrete { n: 6 },
        };
        let dqn = |capacity| {
            let mut c = fame_trainers::dqn::DqnConfig::paper();
            c.replay_capacity = capacity;
            LearnerSettings::Dqn(c)
        };
        // 2 x 700 observation bytes, a 4-byte action, a reward and a flag: 1,409 bytes a transition.
        assert!(check_buffers(&dqn(100_000), &[], &spaces, Some(1 << 30)).is_ok());
        let e = check_buffers(&dqn(1_000_000_000), &[], &spaces, Some(16 << 30)).unwrap_err().to_string();
        assert!(e.contains("1,409,000,000,000 bytes") && e.contains("learner.replay_capacity") && e.contains("17,179,869,184 bytes available"), "{e}");
        assert!(check_buffers(&dqn(usize::MAX / 2), &[], &spaces, None).unwrap_err().to_string().contains("one allocation"));
        // A method's own buffers count with the learner's.
        let meta = [("the meta buffer".to_string(), 20u128 << 30)];
        let e = check_buffers(&dqn(100_000), &meta, &spaces, Some(16 << 30)).unwrap_err().to_string();
        assert!(e.contains("the meta buffer: 21,474,836,480 bytes") && e.contains("learner.replay_capacity"), "{e}");
        assert!(available_bytes().is_some_and(|b| b > 0), "Linux has /proc/meminfo");
    }

    #[test]
    fn networks_wider_than_the_machine_holds_are_refused_with_their_bytes() {
        // `learner.hidden = 65536` passed validation and the process aborted on building SAC's 2^32-value layers.
        let spaces = Spaces {
            observation: Space::Box { shape: vec![39], dtype: Dtype::F32, low: "-inf".into(), high: "inf".into() },
            action: Space::Box { shape: vec![4], dtype: Dtype::F32, low: (-1).into(), high: 1.into() },
        };
        let sac = |hidden, columns| {
            let mut c = fame_trainers::sac::SacConfig::paper();
            (c.hidden, c.replay_capacity, c.columns) = (hidden, 1000, columns);
            LearnerSettings::Sac(c)
        };
        let e = check_buffers(&sac(65536, 1), &[], &spaces, Some(64 << 30)).unwrap_err().to_string();
        assert!(e.contains("the networks (learner.hidden") && e.contains("68,719,476,736 bytes available"), "{e}");
        // The paper's width fits, and so does a ProgressiveNet of ten columns of it, in 1 GiB.
        assert!(check_buffers(&sac(256, 1), &[], &spaces, Some(1 << 30)).is_ok());
        assert!(check_buffers(&sac(256, 10), &[], &spaces, Some(1 << 30)).is_ok());
    }
}
