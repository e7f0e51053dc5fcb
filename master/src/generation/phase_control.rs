//! Step 3 of Algorithm 2: who decides `N_RL` of the next generation and whether a SAC phase
//! runs. With the adaptive module (`aesac`), Eq. 6 and the external control with `RL_Flag`;
//! without it (`esac`, the controls), a fixed `N_RL` and a phase every generation.

use crate::algo::adaptive::Adaptive;
use crate::config::Config;

/// What step 3 decided for the next generation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decision {
    /// `N_RL` of the next generation.
    pub n_rl_next: usize,
    /// Whether a SAC phase runs now.
    pub phase: bool,
    /// The generations whose updates the phase owes: those `RL_Flag` skipped plus this one,
    /// with `sac_catch_up`; else 1.
    pub generations_owed: u64,
}

/// The phase control of a run.
pub enum PhaseControl {
    /// A fixed `N_RL` and a SAC phase every generation.
    Every,
    /// The adaptive module and its `RL_Flag` (generations since the last phase).
    Adaptive { module: Adaptive, rl_flag: u32, catch_up: bool },
}

impl PhaseControl {
    /// The control `cfg` asks for.
    pub fn new(cfg: &Config) -> Self {
        if !cfg.adaptive {
            return PhaseControl::Every;
        }
        let module = Adaptive {
            n_all: cfg.n_all,
            chi: cfg.chi,
            l_min: cfg.l_min,
            l_max: cfg.l_max,
            v_b: cfg.v_b,
            v_max: cfg.v_max,
        };
        PhaseControl::Adaptive { module, rl_flag: 0, catch_up: cfg.sac_catch_up }
    }

    /// `RL_Flag` now (0 without the adaptive module).
    pub fn rl_flag(&self) -> u32 {
        match self {
            PhaseControl::Every => 0,
            PhaseControl::Adaptive { rl_flag, .. } => *rl_flag,
        }
    }

    /// Sets `RL_Flag` (a checkpoint's).
    pub fn set_rl_flag(&mut self, flag: u32) {
        if let PhaseControl::Adaptive { rl_flag, .. } = self {
            *rl_flag = flag;
        }
    }

    /// Decides from the ranks of this generation's RL individuals (`rl_ranks`) and its `N_RL`.
    pub fn decide(&mut self, rl_ranks: &[usize], n_rl: usize) -> Decision {
        match self {
            PhaseControl::Every => Decision { n_rl_next: n_rl, phase: true, generations_owed: 1 },
            PhaseControl::Adaptive { module, rl_flag, catch_up } => {
                let generations_owed = if *catch_up { *rl_flag as u64 + 1 } else { 1 };
                let n_rl_next = module.next_n_rl(rl_ranks); // Eq. 6
                let (phase, flag) = module.control(n_rl_next, *rl_flag);
                *rl_flag = flag;
                Decision { n_rl_next, phase, generations_owed }
            }
        }
    }
}
