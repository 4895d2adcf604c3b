"""Algorithm 1 of the thesis by hand: DeepMPC's recurrent prediction over the horizon and the gradient of
an MPC cost on the predicted positions with respect to the planned forces, in float64 numpy.

The optimisation loop calls this a few hundred times a second with one window, where torch's per-op
overhead and autograd's tape cost more than the arithmetic. The latent state after the 0.7 s of known
history does not depend on the plan, so it is computed once per new sample (`warm`) and reused by every
iteration on that sample, as the thesis's online system keeps its latent state.
"""

from __future__ import annotations

import numpy as np

from dlrobo_cut.data import FUTURE_BLOCKS, PAST_BLOCKS, B


def _sig(z: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-z))


class Rollout:
    """A saved DeepMPC model's weights (scaling folded in: metres and newtons) as numpy arrays."""

    def __init__(self, model) -> None:
        w = {k: v.detach().double().numpy() for k, v in model.state_dict().items()}
        self.Wc, self.bc = w["W_c.weight"], w["W_c.bias"]
        self.Wf, self.bf = w["W_f.weight"], w["W_f.bias"]
        self.Wl, self.bl = w["W_l.weight"], w["W_l.bias"]
        self.Wo = w["W_o.weight"]
        self.Wlc, self.blc = w["W_lc.weight"], w["W_lc.bias"]
        self.Wlp, self.blp = w["W_lp.weight"], w["W_lp.bias"]
        self.Wlo, self.blo = w["W_lo.weight"], w["W_lo.bias"]
        self.Wll = w["W_ll.weight"] if model.recurrent else None
        self.n_x = self.Wo.shape[0]

    def _latent(self, v_cur, v_prev, l_prev):
        h_lc, h_lp = _sig(self.Wlc @ v_cur + self.blc), _sig(self.Wlp @ v_prev + self.blp)
        z = self.Wlo @ (h_lc * h_lp) + self.blo
        if self.Wll is not None and l_prev is not None:
            z = z + self.Wll @ l_prev
        return _sig(z), (h_lc, h_lp)

    def warm(self, v: np.ndarray) -> np.ndarray:
        """The latent state after the known blocks v (PAST_BLOCKS, N_v)."""
        latent = None
        for b in range(1, PAST_BLOCKS):
            latent, _ = self._latent(v[b], v[b - 1], latent)
        return latent

    def forward(self, v_last: np.ndarray, latent: np.ndarray, u: np.ndarray):
        """Relative position blocks (FUTURE_BLOCKS, N_x) for future force blocks u, and the tape."""
        tape, xs, v_cur = [], [], v_last
        for t in range(FUTURE_BLOCKS):
            a_c = _sig(self.Wc @ v_cur + self.bc)
            a_f = _sig(self.Wf @ u[t] + self.bf)
            a_l = _sig(self.Wl @ latent + self.bl)
            x = self.Wo @ (a_c * a_f * a_l)
            v_next = np.concatenate([x, u[t]])
            step = {"v": v_cur, "l": latent, "a": (a_c, a_f, a_l)}
            if t < FUTURE_BLOCKS - 1:
                latent_next, step["lat"] = self._latent(v_next, v_cur, latent)
                step["l_next"] = latent_next
                latent = latent_next
            tape.append(step)
            xs.append(x)
            v_cur = v_next
        return np.array(xs), tape

    def backward(self, tape: list, g_x: np.ndarray) -> np.ndarray:
        """Gradient with respect to the future force blocks (FUTURE_BLOCKS, N_u) from the gradient g_x
        (FUTURE_BLOCKS, N_x) with respect to the predicted blocks (back-propagation through time)."""
        n = len(tape)
        g_v = [np.zeros_like(tape[0]["v"]) for _ in range(n + 1)]
        g_l = [np.zeros_like(tape[0]["l"]) for _ in range(n + 1)]
        g_u = np.zeros((n, self.Wf.shape[1]))
        g_x = g_x.copy()
        for t in range(n - 1, -1, -1):
            step = tape[t]
            if "l_next" in step:  # l(t+1) = latent(v(t+1), v(t), l(t))
                lat = step["l_next"]
                h_lc, h_lp = step["lat"]
                g_z = g_l[t + 1] * lat * (1 - lat)
                g_prod = self.Wlo.T @ g_z
                g_v[t + 1] += self.Wlc.T @ (g_prod * h_lp * h_lc * (1 - h_lc))
                g_v[t] += self.Wlp.T @ (g_prod * h_lc * h_lp * (1 - h_lp))
                if self.Wll is not None:
                    g_l[t] += self.Wll.T @ g_z
            g_x[t] += g_v[t + 1][: self.n_x]  # v(t+1) = (x(t), u(t))
            g_u[t] += g_v[t + 1][self.n_x :]
            a_c, a_f, a_l = step["a"]
            g_h = self.Wo.T @ g_x[t]
            g_v[t] += self.Wc.T @ (g_h * a_f * a_l * a_c * (1 - a_c))
            g_u[t] += self.Wf.T @ (g_h * a_c * a_l * a_f * (1 - a_f))
            g_l[t] += self.Wl.T @ (g_h * a_c * a_f * a_l * (1 - a_l))
        return g_u


def blocks_of(plan: np.ndarray) -> np.ndarray:
    """Future force blocks (FUTURE_BLOCKS, 3B), channel-major, from a plan (FUTURE_BLOCKS * B, 3)."""
    return plan.reshape(FUTURE_BLOCKS, B, 3).transpose(0, 2, 1).reshape(FUTURE_BLOCKS, 3 * B)


def plan_of(blocks: np.ndarray) -> np.ndarray:
    """The inverse of `blocks_of`."""
    return blocks.reshape(FUTURE_BLOCKS, 3, B).transpose(0, 2, 1).reshape(FUTURE_BLOCKS * B, 3)


def positions(x_blocks: np.ndarray, anchor: np.ndarray) -> np.ndarray:
    """Absolute positions (FUTURE_BLOCKS * B, 3): each block relative to the last of the one before."""
    rel = x_blocks.reshape(FUTURE_BLOCKS, 3, B).transpose(0, 2, 1)  # (T, B, 3)
    ends = np.cumsum(rel[:, -1, :], axis=0)
    offsets = np.vstack([np.zeros((1, 3)), ends[:-1]])
    return (rel + offsets[:, None, :]).reshape(-1, 3) + anchor


def positions_grad(g_pos: np.ndarray) -> np.ndarray:
    """Gradient with respect to the relative blocks from one with respect to the absolute positions."""
    g = g_pos.reshape(FUTURE_BLOCKS, B, 3)
    later = np.cumsum(g.sum(axis=1)[::-1], axis=0)[::-1]  # sum over blocks s >= t
    g_rel = g.copy()
    g_rel[:-1, -1, :] += later[1:]  # a block's last position offsets every later block
    return g_rel.transpose(0, 2, 1).reshape(FUTURE_BLOCKS, 3 * B)
