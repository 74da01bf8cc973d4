"""Peer side of benchmarks/peers.py, run in its own interpreter with imitation installed (not npbrs).

Reads IN.npz (dense transition matrix trans (S, A, S), state rewards (R, S), discount, horizon, repeats) and
writes OUT.npz: imitation's finite-horizon maximum-causal-entropy backup (``mce_partition_fh``) for every
reward, its first-step Q (R, S, A) and policy, and the least CPU time of one reward's solve.

    python peer_imitation.py IN.npz OUT.npz
"""

import sys
import time
from types import SimpleNamespace

import numpy as np
from imitation.algorithms.mce_irl import mce_partition_fh


def main(inp, out):
    d = np.load(inp)
    trans, rewards = d["trans"], d["rewards"]
    discount, horizon, repeats = float(d["discount"]), int(d["horizon"]), int(d["repeats"])
    median = str(d["statistic"]) == "median" if "statistic" in d.files else False
    S, A, _ = trans.shape
    env = SimpleNamespace(horizon=horizon, state_dim=S, action_dim=A, transition_matrix=trans,
                          reward_matrix=rewards[0])
    q0, pi0 = [], []
    for r in rewards:
        _, Q, pi = mce_partition_fh(env, reward=r, discount=discount)
        q0.append(Q[0])
        pi0.append(pi[0])
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        mce_partition_fh(env, reward=rewards[0], discount=discount)
        times.append(time.process_time() - t0)
    import imitation

    np.savez(out, q0=np.stack(q0), pi0=np.stack(pi0), solve_s=float(np.median(times)) if median else min(times),
             version=np.asarray(imitation.__version__))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
