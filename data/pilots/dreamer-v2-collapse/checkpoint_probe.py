"""Reward head and critic of a DreamerV2 LavaProof checkpoint: `python checkpoint_probe.py CKPT SEED`. On replayed
rows whose true reward is 0, is there a positive bias, and how big is bias / (1 - γ)? (see diagnose.py)"""
import sys
import numpy as np, torch, cloudpickle
from otta_lib.experiments.presets import worldcloner_sweep
from otta_lib.agents.dreamer import family
torch.set_num_threads(1)
ckpt, seed = sys.argv[1], int(sys.argv[2])
spec = next(s for s in worldcloner_sweep("small") if s.novelty == "LavaProof" and s.agent == "dreamerv2" and s.seed == seed)
agent = family.build(spec, family.make_config(spec)).agent
state = cloudpickle.load(open(ckpt, "rb"))
for name, value in state["nets"].items():
    getattr(agent, name).load_state_dict(value)
agent.replay.load_state_dict(state["replay"])
preds, trues, vals = [], [], []
rng = np.random.default_rng(1)
with torch.no_grad():
    for _ in range(20):
        starts, batch = agent.replay.sample(16, rng)
        embed = agent.wm.encoder(agent._obs_tensor(batch["obs"]))
        h, z, _, _ = agent.wm.rssm.observe(embed, torch.from_numpy(batch["action"]), torch.from_numpy(batch["is_first"]), agent.gen)
        lat, _ = agent.wm.latent(h, z)
        preds.append(agent.wm.reward.mean(lat).numpy().ravel()); trues.append(batch["reward"].ravel())
        vals.append(agent.slow_critic.mean(lat).numpy().ravel())
p, t, v = map(np.concatenate, (preds, trues, vals))
zero = t == 0
print(f"rows {len(t)}, rewarded {(~zero).sum()}; reward pred on r=0 rows: mean {p[zero].mean():+.4f} "
      f"p5 {np.percentile(p[zero],5):+.4f} p50 {np.median(p[zero]):+.4f} p95 {np.percentile(p[zero],95):+.4f}; "
      f"on rewarded rows mean {p[~zero].mean():.3f} (true {t[~zero].mean():.3f})")
print(f"mean bias / (1 - gamma) = {p[zero].mean() / (1 - state['config']['gamma']):.3f}; critic value mean {v.mean():.3f} max {v.max():.3f}")
