"""Speed of the BeTrans GPT on CPU: a pre-training step, and per-env-step inference.

(a) One training step (prediction_losses, backward, Adam) at batch 32 x 125 tokens, and its
    matmul FLOP/s as a share of a 2048 x 2048 fp32 torch.mm timed in the same process.
(b) Per env step cost of the latent for 1, 16 and 64 environments: recomputing a full window
    (24 steps + s_t = 121 tokens) against appending 5 tokens to a KV cache.

(c) Attention's share of (a): the fused scaled-dot-product attention forward and backward
    alone at (a)'s shapes, times n_layer, against the whole step. Its cost grows with the
    window's square: at the paper profile's window (the previous episode of the default
    co-pass, 2 x 51 steps = 510 tokens, ``--block-size 510 --n-embd 64 --n-head 4``) it is
    most of a BeTrans training step on a CPU.

Run: python benchmarks/bench_gpt.py [--threads 1] [--n-layer 2] [--n-embd 192 --n-head 12]
     [--block-size 125]
"""

import argparse

import torch
import torch.nn.functional as F
from timing import matmul_peak_flops, timeit

from betrans.envs.core import N_ACTIONS, OBS_DIM
from betrans.latents.betrans.losses import prediction_losses
from betrans.latents.gpt import TOKENS_PER_STEP, BehaviourTransformer, GPTConfig


def steps(B: int, T: int, extra_state: bool = False) -> dict:
    return {
        "states": torch.rand(B, T + extra_state, OBS_DIM) * 2 - 1,
        "actions": torch.randint(0, N_ACTIONS, (B, T)),
        "rewards": torch.rand(B, T),
        "next_states": torch.rand(B, T, OBS_DIM) * 2 - 1,
        "dones": torch.zeros(B, T),
    }


def matmul_flops(cfg: GPTConfig, B: int, L: int) -> float:
    """Matmul FLOPs of forward + backward for B windows of L tokens.

    6 * N * tokens for the block linears (N = 12 H^2 per layer: qkv 3H^2, proj H^2, MLP 8H^2;
    2 FLOPs per weight forward, 4 backward), plus attention's QK^T and AV counted over the
    full L x L square (nanoGPT/PaLM convention, causal masking not subtracted):
    12 * n_layer * L * H per token. Token embeddings and heads act on a fifth of the tokens
    each with tiny widths (< 1% here) and are left out; LayerNorm, GELU, softmax are not
    matmuls.
    """
    H, tokens = cfg.n_embd, B * L
    return 6 * 12 * cfg.n_layer * H * H * tokens + 12 * cfg.n_layer * L * H * tokens


def bench_training(cfg: GPTConfig) -> None:
    B, L = 32, cfg.block_size
    torch.manual_seed(0)
    model = BehaviourTransformer(cfg).train()
    opt = torch.optim.Adam(model.parameters(), lr=4e-4)
    batch = steps(B, L // TOKENS_PER_STEP)
    batch["actions"] = F.one_hot(batch["actions"], N_ACTIONS).float()
    mask = torch.ones(batch["rewards"].shape, dtype=torch.bool)

    def train_step() -> None:
        loss = prediction_losses(model.readouts(model(**batch)), batch, mask)["total"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    t = timeit(train_step, reps=5)
    bench_attention(cfg, B, L, t)
    peak = matmul_peak_flops()
    achieved = matmul_flops(cfg, B, L) / t
    print(
        f"(a) training step, batch {B} x {L} tokens, n_layer={cfg.n_layer}: {t * 1e3:.1f} ms "
        f"({t * 1e3 / cfg.n_layer:.1f} ms per layer)"
    )
    print(
        f"    matmul FLOP/s: {achieved / 1e9:.1f} GFLOP/s = {100 * achieved / peak:.0f}% of "
        f"fp32 torch.mm 2048^2 ({peak / 1e9:.1f} GFLOP/s)"
    )


def bench_attention(cfg: GPTConfig, B: int, L: int, step_s: float) -> None:
    hd = cfg.n_embd // cfg.n_head
    q, k, v = (torch.randn(B, cfg.n_head, L, hd, requires_grad=True) for _ in "qkv")

    def attention() -> None:
        F.scaled_dot_product_attention(q, k, v, is_causal=True).sum().backward()

    t = timeit(attention, reps=5) * cfg.n_layer
    print(
        f"(c) attention forward + backward, {cfg.n_layer} layer(s) x {B} x {cfg.n_head} heads "
        f"x {L} tokens (head dim {hd}): {t * 1e3:.1f} ms = {100 * t / step_s:.0f}% of (a)"
    )


@torch.no_grad()
def bench_inference(cfg: GPTConfig, n_envs: int) -> None:
    torch.manual_seed(0)
    model = BehaviourTransformer(cfg).eval()
    T = (cfg.block_size - 1) // TOKENS_PER_STEP  # full steps before s_t: 24
    window = steps(n_envs, T, extra_state=True)  # 5T + 1 tokens
    reps = 5 if n_envs <= 16 else 3
    t_full = timeit(lambda: model(**window), reps=reps)

    def chunk(t: int) -> dict:
        """Tokens a_{t-1}, r_t, s_t, d_t, s_t: the robot's one call per env step."""
        return {
            "actions": window["actions"][:, t - 1 : t],
            "rewards": window["rewards"][:, t - 1 : t],
            "next_states": window["next_states"][:, t - 1 : t],
            "dones": window["dones"][:, t - 1 : t],
            "states": window["states"][:, t : t + 1],
        }

    chunks = [chunk(t) for t in range(1, T + 1)]
    cache = model.init_cache(n_envs)

    def fill_window() -> None:  # s_0, then T calls of 5 tokens: 1 .. 5T+1 tokens in cache
        cache.reset()
        model.step(cache, states=window["states"][:, :1])
        for c in chunks:
            model.step(cache, **c)

    t_fill = timeit(fill_window, reps=reps) / (T + 1)
    # restart policy keeping 12..24 steps of look-back: every 12 steps recompute a 12-step
    # prefix (61 tokens), then append 12 env steps through the cache
    half = T // 2
    prefix = {k: v[:, : half + (k == "states")] for k, v in window.items()}

    def half_window() -> None:
        cache.reset()
        model.step(cache, **prefix)
        for c in chunks[half:]:
            model.step(cache, **c)

    t_restart = timeit(half_window, reps=reps) / (T - half)
    print(
        f"(b) {n_envs:3d} envs, n_layer={cfg.n_layer}, per env step: full window "
        f"({5 * T + 1} tokens) {t_full * 1e3:7.2f} ms | KV cache 5 tokens {t_fill * 1e3:6.2f} ms"
        f" ({t_full / t_fill:4.1f}x) | cache + {half}-step prefix every {T - half} steps "
        f"{t_restart * 1e3:6.2f} ms ({t_full / t_restart:4.1f}x)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--n-layer", type=int, default=2)
    parser.add_argument("--n-embd", type=int, default=192)
    parser.add_argument("--n-head", type=int, default=12)
    parser.add_argument("--block-size", type=int, default=125)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cfg = GPTConfig(
        obs_dim=OBS_DIM,
        n_actions=N_ACTIONS,
        n_layer=args.n_layer,
        n_embd=args.n_embd,
        n_head=args.n_head,
        block_size=args.block_size,
    )
    print(
        f"torch {torch.__version__}, {args.threads} thread(s), H={cfg.n_embd}, "
        f"{cfg.n_head} heads, block_size={cfg.block_size}"
    )
    bench_training(cfg)
    for n_envs in (1, 16, 64):
        bench_inference(cfg, n_envs)


if __name__ == "__main__":
    main()
