"""Batched forward kinematics with Jacobians: microseconds per posture, numpy vs CasADi.

Times ``forward_kinematics(body, q, jacobians=True)`` (6 landmarks, stylus pose, the 6 x 3 x 10
landmark Jacobians and the 6 x 10 stylus Jacobian) on one core for 500, 5,000 and 50,000
postures, against two baselines run in the same process on the same postures:

- ``casadi_map``: the same model traced symbolically (graphpose.model.symbolic) with its Jacobians by
  automatic differentiation, evaluated by ``Function.map(N)`` (CasADi's virtual machine);
- ``loop``: the numpy code called once per posture (what a Python loop over particles costs).

Run: python bench/bench_kinematics.py [--repeats 5]
Target (issue 2): under 2 us per posture at 50,000 postures.
"""

from __future__ import annotations

import argparse

import numpy as np  # noqa: E402

from _timing import best_of  # noqa: E402  (sets one-core threading first)
from graphpose.model.joints import N_JOINTS, sample_uniform  # noqa: E402
from graphpose.model.kinematics import BodyModel, forward_kinematics  # noqa: E402


def casadi_batched(body: BodyModel, n: int):
    import casadi as ca

    from graphpose.model.symbolic import forward_kinematics_function

    fk = forward_kinematics_function(body)
    q, lengths = ca.SX.sym("q", N_JOINTS), ca.SX.sym("lengths", 5)
    landmarks, position, rotation = fk(q, lengths)
    outputs = [landmarks, position, rotation, ca.jacobian(ca.vec(landmarks), q), ca.jacobian(position, q)]
    single = ca.Function("fk_jac", [q, lengths], outputs)
    return single.map(n), body.lengths.as_array()


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    body = BodyModel()
    rng = np.random.default_rng(0)
    print(f"{'postures':>9} {'numpy us/posture':>17} {'casadi_map us/posture':>22} {'ratio':>6}")
    for n in (500, 5_000, 50_000):
        q = sample_uniform(rng, n)
        forward_kinematics(body, q, jacobians=True)  # warm the allocator
        t_numpy = best_of(args.repeats, lambda q=q: forward_kinematics(body, q, jacobians=True))
        mapped, lengths = casadi_batched(body, n)
        q_columns = np.ascontiguousarray(q.T)
        t_casadi = best_of(max(1, args.repeats // 2),
                           lambda mapped=mapped, q_columns=q_columns, lengths=lengths: mapped(q_columns, lengths))
        print(f"{n:>9} {1e6 * t_numpy / n:>17.2f} {1e6 * t_casadi / n:>22.2f} {t_casadi / t_numpy:>5.1f}x")
    n_loop = 500
    q = sample_uniform(rng, n_loop)
    t_loop = best_of(2, lambda: [forward_kinematics(body, qi, jacobians=True) for qi in q])
    t_batch = best_of(args.repeats, lambda: forward_kinematics(body, q, jacobians=True))
    print(f"\nper-posture Python loop over {n_loop}: {1e6 * t_loop / n_loop:.1f} us/posture, "
          f"{t_loop / t_batch:.0f}x the batched call")


if __name__ == "__main__":
    main()
