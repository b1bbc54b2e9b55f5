"""Published scores the benchmarks normalise by and report beside ours, in one place (each block names where
its numbers come from). aggregate.py and atari100k.py import them from here.
"""

# DER at 100k, random and human scores: the SPR paper's analysis notebook (mila-iqia/spr,
# analysis/100k_comparison.ipynb); random and human match google-research/rliable (the sources named below)
SCORES = {  # game: (DER, random, human)
    "Alien": (739.9, 227.8, 7127.7), "Amidar": (188.6, 5.8, 1719.5), "Assault": (431.2, 222.4, 742.0),
    "Asterix": (470.8, 210.0, 8503.3), "BankHeist": (51.0, 14.2, 753.1), "BattleZone": (10124.6, 2360.0, 37187.5),
    "Boxing": (0.2, 0.1, 12.1), "Breakout": (1.9, 1.7, 30.5), "ChopperCommand": (861.8, 811.0, 7387.8),
    "CrazyClimber": (16185.3, 10780.5, 35829.4), "DemonAttack": (508.0, 152.1, 1971.0), "Freeway": (27.9, 0.0, 29.6),
    "Frostbite": (866.8, 65.2, 4334.7), "Gopher": (349.5, 257.6, 2412.5), "Hero": (6857.0, 1027.0, 30826.4),
    "Jamesbond": (301.6, 29.0, 302.8), "Kangaroo": (779.3, 52.0, 3035.0), "Krull": (2851.5, 1598.0, 2665.5),
    "KungFuMaster": (14346.1, 258.5, 22736.3), "MsPacman": (1204.1, 307.3, 6951.6), "Pong": (-19.3, -20.7, 14.6),
    "PrivateEye": (97.8, 24.9, 69571.3), "Qbert": (1152.9, 163.9, 13455.0), "RoadRunner": (9600.0, 11.5, 7845.0),
    "Seaquest": (354.1, 68.4, 42054.7), "UpNDown": (2877.4, 533.4, 11693.2),
}

# RL Baselines3 Zoo's benchmark.md: one trained agent per env, deterministic evaluation, 1M steps, PyBullet
# *BulletEnv-v0 (DLR-RM/rl-baselines3-zoo, benchmark.md). (mean, std) of its return, rounded
# (SAC HopperBulletEnv-v0 is 2,603.494 ± 164.322 there: 2,603, where an earlier copy had 2,604)
RL_ZOO_1M = {  # (algorithm, env id): (mean, std)
    ("sac", "HalfCheetahBulletEnv-v0"): (2792, 12), ("td3", "HalfCheetahBulletEnv-v0"): (2822, 20),
    ("sac", "HopperBulletEnv-v0"): (2603, 164), ("td3", "HopperBulletEnv-v0"): (2682, 28),
    ("sac", "Walker2DBulletEnv-v0"): (2292, 14), ("td3", "Walker2DBulletEnv-v0"): (2214, 231),
    ("sac", "AntBulletEnv-v0"): (3073, 175), ("td3", "AntBulletEnv-v0"): (3300, 55),
}

# MaPER's Table C.3 (the paper, Appendix C): each replay scheme's "holistic performance" per domain, normalised
# by MaPER's (1.00). "RANDOM" there is uniform replay, our mode `uniform`; N/A entries are left out.
TABLE_C3 = {
    "mfrl-continuous": {"maper": 1.00, "uniform": 0.68, "per": 0.27, "lfiw": 0.68},  # SAC and TD3
    "mfrl-discrete": {"maper": 1.00, "per": 0.75},  # Rainbow
    "mbrl-continuous": {"maper": 1.00, "uniform": 0.80},  # MBPO
}
