"""The paper's own figures (Dong & Li, "Adaptive Evolutionary Reinforcement Learning with Policy
Direction"), quoted as the paper's: they are facts of the paper, not of the cells."""

# Table 2: the mean over five seeds of the convergence results on the -v2 tasks.
TABLE2 = {
    ("HalfCheetah-v5", "aesac"): 11806.57, ("HalfCheetah-v5", "esac"): 9770.95, ("HalfCheetah-v5", "sac"): 10837.55,
    ("Hopper-v5", "aesac"): 3629.53, ("Hopper-v5", "esac"): 3360.87, ("Hopper-v5", "sac"): 3250.03,
    ("Walker2d-v5", "aesac"): 4882.81, ("Walker2d-v5", "esac"): 4408.56, ("Walker2d-v5", "sac"): 4156.62,
    ("Swimmer-v5", "aesac"): 141.91, ("Swimmer-v5", "esac"): 96.00, ("Swimmer-v5", "sac"): 75.46,
}
SEEDS = 5                     # "Experiments are performed with five different random seeds"
TABLE3_EPISODES = 1000        # Table 3 is "after running 1000 episodes in the HalfCheetah environment"
EPISODE_STEPS = 1000          # a MuJoCo episode's length at most (its time limit)
TABLE3_HOURS = {"esac": 25.98, "sac": 5.81, "es": 19.95, "aesac": 31.36}
N_ALL = 10                    # Table 1


def table2_gain(task, a="aesac", b="esac"):
    """The paper's Table 2 mean of a over b's, less one."""
    return TABLE2[(task, a)] / TABLE2[(task, b)] - 1
