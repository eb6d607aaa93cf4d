//! The machine a measurement ran on, as every benchmark prints it: the CPU model, the widest vector ISA it
//! has, its cores and its nominal f32 peak, so that figures from different machines compare as fractions
//! of what each machine could do. (bench/machine.py prints the same line for the PyTorch benchmarks.)

/// The CPU a measurement runs on.
#[derive(Clone, Debug, PartialEq)]
pub struct Machine {
    /// `model name` of /proc/cpuinfo.
    pub model: String,
    /// The widest vector ISA the CPU has: `AVX-512`, `AVX2` or `none`.
    pub isa: &'static str,
    /// Logical CPUs this process may use.
    pub cores: usize,
    /// The nominal clock in GHz: the one in the model name (`@ 2.60GHz`), else /proc/cpuinfo's `cpu MHz`.
    pub ghz: Option<f64>,
}

impl Machine {
    /// This machine.
    pub fn this() -> Machine {
        let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let field = |key: &str| cpuinfo.lines().find(|l| l.starts_with(key)).and_then(|l| l.split_once(':')).map(|(_, v)| v.trim().to_string());
        let model = field("model name").unwrap_or_else(|| "unknown CPU".into());
        let from_model = model.rsplit_once('@').and_then(|(_, f)| f.trim().strip_suffix("GHz")).and_then(|f| f.trim().parse().ok());
        let ghz = from_model.or_else(|| field("cpu MHz").and_then(|m| m.parse::<f64>().ok()).map(|m| m / 1000.0));
        Machine { model, isa: isa(), cores: std::thread::available_parallelism().map_or(1, |n| n.get()), ghz }
    }

    /// f32 lanes of the ISA's vectors.
    pub fn lanes(&self) -> usize {
        match self.isa {
            "AVX-512" => 16,
            "AVX2" => 8,
            _ => 1,
        }
    }

    /// The nominal f32 peak of one core in GFLOP/s: clock x lanes x 2 (a fused multiply-add) x 2 FMA units
    /// (what the Xeon and EPYC cores of this project's machines issue per cycle; an assumption, not read).
    pub fn peak_gflops_per_core(&self) -> Option<f64> {
        self.ghz.map(|g| g * self.lanes() as f64 * 2.0 * 2.0)
    }

    /// `gflops` achieved on `cores` cores as a share of their nominal peak (`"12.3% of 2 cores' nominal
    /// peak"`; empty when the clock is unknown).
    pub fn share_of_peak(&self, gflops: f64, cores: usize) -> String {
        self.peak_gflops_per_core().map_or(String::new(), |p| {
            let whose = if cores == 1 { "one core's".to_string() } else { format!("{cores} cores'") };
            format!("{:.1}% of {whose} nominal peak", 100.0 * gflops / (p * cores as f64))
        })
    }

    /// One line: `machine: MODEL, ISA, N cores, nominal f32 peak P GFLOP/s per core`.
    pub fn line(&self) -> String {
        let peak = self.peak_gflops_per_core().map_or("unknown".into(), |p| format!("{p:.0} GFLOP/s per core"));
        format!("machine: {}, {}, {} cores, nominal f32 peak {peak} (clock x {} lanes x FMA x 2 units)", self.model, self.isa, self.cores, self.lanes())
    }
}

#[cfg(target_arch = "x86_64")]
fn isa() -> &'static str {
    if std::arch::is_x86_feature_detected!("avx512f") {
        "AVX-512"
    } else if std::arch::is_x86_feature_detected!("avx2") {
        "AVX2"
    } else {
        "none"
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn isa() -> &'static str {
    "none"
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_peak_is_clock_times_lanes_times_four() {
        let m = Machine { model: "Intel(R) Xeon(R) Processor @ 2.60GHz".into(), isa: "AVX-512", cores: 2, ghz: Some(2.6) };
        assert_eq!(m.peak_gflops_per_core(), Some(2.6 * 64.0));
        assert!(m.line().contains("AVX-512, 2 cores, nominal f32 peak 166 GFLOP/s per core"), "{}", m.line());
        assert_eq!(m.share_of_peak(16.64, 1), "10.0% of one core's nominal peak");
        assert_eq!(m.share_of_peak(33.28, 2), "10.0% of 2 cores' nominal peak");
        let here = Machine::this();
        assert!(here.cores >= 1 && ["AVX-512", "AVX2", "none"].contains(&here.isa));
    }
}
