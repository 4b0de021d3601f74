#!/usr/bin/env python3
"""The same network as stellar-policy (T-Stellar / w/o KS / w/o VAE / ER variants of
operators/policy), built in PyTorch eager from the same PolicyConfig JSON, and timed on one
training step (forward, L_total, backward, AdamW) per batch size.

Usage: bench_policy_torch.py CONFIG.json [--batches 32,128] [--steps N] [--warmup W]
                             [--threads T] [--prior-k K]
Prints one JSON object per line: {"batch": B, "step_ms": ..., "params": ...}.
operators/policy/examples/bench_policy.rs runs this next to its own tch timings.
Module by module it mirrors the Rust files named in the comments; the parameter count it
prints must equal the Rust one (the example checks).
"""
import argparse
import json
import math
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


def mlp(i, h, o, hidden_layers):  # mlp.rs
    layers, d = [], i
    for _ in range(hidden_layers):
        layers += [nn.Linear(d, h), nn.GELU()]
        d = h
    layers.append(nn.Linear(d, o))
    return nn.Sequential(*layers)


def sinusoidal(x, dim):  # posenc.rs
    half = dim // 2
    freqs = torch.exp(torch.arange(half, dtype=torch.float32) * (-math.log(10000.0) / max(half, 1)))
    args = x.float().unsqueeze(-1) * freqs.unsqueeze(0)
    enc = torch.cat([args.sin(), args.cos()], -1)
    return F.pad(enc, (0, 1)) if dim % 2 else enc


def groups(c):
    return next(g for g in range(8, 0, -1) if c % g == 0)


class FilmBlock(nn.Module):  # vision.rs
    def __init__(self, i, o, stride, cond):
        super().__init__()
        self.conv1 = nn.Conv2d(i, o, 3, stride, 1, bias=False)
        self.gn1 = nn.GroupNorm(groups(o), o)
        self.conv2 = nn.Conv2d(o, o, 3, 1, 1, bias=False)
        self.gn2 = nn.GroupNorm(groups(o), o)
        self.film = nn.Linear(cond, 2 * o)
        nn.init.zeros_(self.film.weight)
        self.down = None
        if stride != 1 or i != o:
            self.down = nn.Sequential(nn.Conv2d(i, o, 1, stride, bias=False), nn.GroupNorm(groups(o), o))

    def forward(self, x, lang):
        h = F.relu(self.gn1(self.conv1(x)))
        h = self.gn2(self.conv2(h))
        g, b = self.film(lang)[:, :, None, None].chunk(2, 1)
        h = h * (g + 1.0) + b
        s = x if self.down is None else self.down(x)
        return F.relu(h + s)


class FilmResNet(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        v, w = cfg["vision"], cfg["width"]
        c0 = v["channels"][0]
        self.stem = nn.Conv2d(3, c0, 3, 2, 1, bias=False)
        self.stem_gn = nn.GroupNorm(groups(c0), c0)
        blocks, c_in = [], c0
        for s, c in enumerate(v["channels"]):
            for b in range(v["blocks_per_stage"]):
                blocks.append(FilmBlock(c_in, c, 2 if s > 0 and b == 0 else 1, w))
                c_in = c
        self.blocks = nn.ModuleList(blocks)
        self.proj = nn.Linear(c_in, w)
        n = v["tokens_per_camera"]
        rows = max(r for r in range(1, n + 1) if n % r == 0 and r * r <= n)
        self.grid = (rows, n // rows)

    def forward(self, img, lang):
        h = F.relu(self.stem_gn(self.stem(img)))
        for b in self.blocks:
            h = b(h, lang)
        h = F.adaptive_avg_pool2d(h, self.grid).flatten(2, 3).transpose(1, 2)
        return self.proj(h)


class Prior:  # prior.rs (KnowledgeSnapshotTensors)
    def __init__(self, k, d, gen):
        self.log_w = torch.log(torch.full([k], 1.0 / k))
        self.means = torch.randn(k, d, generator=gen)
        self.var = torch.full([k, d], 0.5)

    def resp(self, z):
        with torch.no_grad():
            diff = z.detach().unsqueeze(1) - self.means.unsqueeze(0)
            maha = (diff.square() / self.var.unsqueeze(0)).sum(-1)
            log_n = -0.5 * (maha + self.var.log().sum(-1).unsqueeze(0) + z.shape[1] * math.log(2 * math.pi))
            return (log_n + self.log_w).softmax(-1)

    def kl(self, mu, logvar, p):
        m, v = self.means.unsqueeze(0), self.var.unsqueeze(0)
        mu, lv = mu.unsqueeze(1), logvar.unsqueeze(1)
        kl = 0.5 * ((v.log() - lv) + (lv.exp() + (mu - m).square()) / v - 1.0).sum(-1)
        return (kl * p).sum(-1)


class SwiGlu(nn.Module):  # moe.rs
    def __init__(self, w, h, p):
        super().__init__()
        self.w1, self.w3, self.w2 = nn.Linear(w, h, bias=False), nn.Linear(w, h, bias=False), nn.Linear(h, w, bias=False)
        self.p = p

    def forward(self, x):
        return self.w2(F.dropout(F.silu(self.w1(x)) * self.w3(x), self.p, self.training))


class Block(nn.Module):  # transformer.rs
    def __init__(self, cfg, route_dim):
        super().__init__()
        w, t, m = cfg["width"], cfg["transformer"], cfg["moe"]
        self.ln1, self.ln2 = nn.LayerNorm(w), nn.LayerNorm(w)
        self.qkv, self.proj = nn.Linear(w, 3 * w), nn.Linear(w, w)
        self.router = mlp(route_dim, m["router_hidden"], m["experts"], m["router_hidden_layers"])
        self.experts = nn.ModuleList(SwiGlu(w, t["mlp_hidden"], t["mlp_dropout"]) for _ in range(m["experts"]))
        self.heads, self.top_k = t["heads"], m["top_k"]
        self.attn_p, self.resid_p = t["attn_dropout"], t["resid_dropout"]

    def route(self, f_ro):
        probs = self.router(f_ro).softmax(-1)
        if self.training:
            with torch.no_grad():
                idx = torch.multinomial(probs, self.top_k, replacement=False)
        else:
            idx = probs.topk(self.top_k, -1).indices
        chosen = probs.gather(1, idx)
        chosen = chosen / chosen.sum(-1, keepdim=True)
        return probs, idx, torch.zeros_like(probs).scatter(1, idx, chosen)

    def forward(self, x, f_ro):
        b, t, w = x.shape
        qkv = self.qkv(self.ln1(x)).view(b, t, 3, self.heads, w // self.heads).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2], dropout_p=self.attn_p if self.training else 0.0)
        x = x + F.dropout(self.proj(y.transpose(1, 2).reshape(b, t, w)), self.resid_p, self.training)
        probs, idx, gates = self.route(f_ro)
        h = self.ln2(x)
        out = torch.zeros_like(h)
        chosen = F.one_hot(idx, len(self.experts)).sum(1)
        for e, expert in enumerate(self.experts):
            sel = chosen[:, e].nonzero().squeeze(-1)
            if sel.numel() == 0:
                continue
            out = out.index_add(0, sel, expert(h.index_select(0, sel)) * gates[sel, e].view(-1, 1, 1))
        x = x + F.dropout(out, self.resid_p, self.training)
        e = probs.shape[1]
        f = F.one_hot(idx, e).float().sum(1).mean(0) / idx.shape[1]
        return x, e * (probs.mean(0) * f).sum()


class Policy(nn.Module):  # policy.rs
    def __init__(self, cfg, prior_k, gen):
        super().__init__()
        self.cfg = cfg
        w, v, k = cfg["width"], cfg["vae"], cfg["knowledge"]
        self.variant = cfg["variant"]
        if self.variant == "ts_stellar":
            raise SystemExit("bench_policy_torch.py mirrors the one-level variants (er, wo_vae, wo_ks, t_stellar)")
        self.cams = cfg["data"]["cameras"]
        self.n_obs = v_tokens = cfg["vision"]["tokens_per_camera"] * len(self.cams)
        self.lang_proj = nn.Linear(cfg["text"]["dim"], w)
        self.resnets = nn.ModuleDict({kind: FilmResNet(cfg) for kind in sorted({c["kind"] for c in self.cams})})
        self.proprio = nn.Linear(cfg["data"]["proprio_dim"], w)
        self.register_buffer("obs_pos", sinusoidal(torch.arange(v_tokens).float(), w))
        obs = v_tokens * w
        self.has_know = self.variant != "er"
        self.det = self.variant == "wo_vae"
        L = v["latent_dim"]
        routing = cfg["routing"]
        self.use_r, self.use_s = routing in ("full", "f_r_only"), routing in ("full", "f_s_only")
        if self.has_know:
            self.encoder = mlp(2 * w + obs, v["hidden"], L if self.det else 2 * L, v["task_encoder_layers"])
            if not self.det:
                self.decoder = mlp(L, v["hidden"], w + obs, v["decoder_layers"] - 1)
            self.embed = nn.Embedding(k["max_components"], k["embed_dim"])
            per = L + (L if self.use_r else 0) + (k["embed_dim"] if self.use_s else 0)
            self.know_proj = nn.Linear(per, w)
            self.prior = Prior(1, L, gen) if self.variant == "wo_ks" else Prior(prior_k, L, gen)
        a, ah = cfg["data"]["action_dim"], cfg["action_head"]
        tokens = 1 + int(self.has_know) + 1 + v_tokens + 1 + cfg["chunk"]
        self.noise_mlp = mlp(w, w, w, 1)
        self.act_in = nn.Linear(a, w)
        self.pos = nn.Parameter(torch.randn(tokens, w) * 0.02)
        self.blocks = nn.ModuleList(Block(cfg, w * (2 + int(self.has_know))) for _ in range(cfg["transformer"]["layers"]))
        self.ln_f = nn.LayerNorm(w)
        self.act_out = mlp(w, ah["hidden"], a, ah["hidden_layers"])

    def forward(self, images, proprio, lang, actions):
        cfg, e = self.cfg, self.cfg["edm"]
        lang = self.lang_proj(lang)
        e_obs = torch.cat([self.resnets[c["kind"]](images[c["name"]], lang) for c in self.cams], 1) + self.obs_pos
        e_pro = self.proprio(proprio)
        zero = torch.zeros(())
        rl = ro = kl = zero
        know = None
        if self.has_know:
            flat = e_obs.flatten(1, 2)
            h = self.encoder(torch.cat([lang, flat, e_pro], -1))
            if self.det:
                z = mu = h
            else:
                mu, logvar = h.split(h.shape[1] // 2, -1)
                logvar = logvar.clamp(-20.0, 10.0)
                z = mu + (0.5 * logvar).exp() * torch.randn_like(mu)
                rec = self.decoder(z)
                w = cfg["width"]
                rl = F.mse_loss(rec[:, :w], lang.detach())
                ro = F.mse_loss(rec[:, w:], flat.detach())
            p = self.prior.resp(z)
            if not self.det:
                kl = self.prior.kl(mu, logvar, p).mean()
            parts = [z]
            if self.use_r:
                parts.append((p.unsqueeze(-1) * (z.unsqueeze(1) - self.prior.means.unsqueeze(0)).abs()).sum(1))
            if self.use_s:
                kk = min(cfg["knowledge"]["top_k"], p.shape[1])
                vals, idx = p.topk(kk, -1)
                parts.append((self.embed(idx) * vals.unsqueeze(-1)).sum(1))
            know = self.know_proj(torch.cat(parts, -1))
        # EDM: training sigma, preconditioning, score matching.
        b = actions.shape[0]
        cdf = lambda s: 1.0 / (1.0 + math.exp(-(math.log(s) - e["train_loc"]) / e["train_scale"]))
        lo, hi = cdf(e["sigma_min"]), cdf(e["sigma_max"])
        u = torch.rand(b) * (hi - lo) + lo
        sigma = (torch.logit(u) * e["train_scale"] + e["train_loc"]).exp().clamp(e["sigma_min"], e["sigma_max"])
        sd = e["sigma_data"]
        c_skip = sd**2 / (sigma**2 + sd**2)
        c_out = sigma * sd / (sigma**2 + sd**2).sqrt()
        c_in = (sigma**2 + sd**2).rsqrt()
        c_noise = sigma.log() / 4.0
        v = lambda t: t.view(-1, 1, 1)
        x = actions + torch.randn_like(actions) * v(sigma)
        e_noise = self.noise_mlp(sinusoidal(c_noise, cfg["width"]))
        f_ro = torch.cat(([know] if know is not None else []) + [lang, e_noise], -1)
        toks = [e_noise.unsqueeze(1)] + ([know.unsqueeze(1)] if know is not None else [])
        toks += [lang.unsqueeze(1), e_obs, e_pro.unsqueeze(1), self.act_in(x * v(c_in))]
        h = torch.cat(toks, 1) + self.pos.unsqueeze(0)
        bals = []
        for blk in self.blocks:
            h, bal = blk(h, f_ro)
            bals.append(bal)
        f = self.act_out(self.ln_f(h[:, -cfg["chunk"]:]))
        target = (actions - x * v(c_skip)) / v(c_out)
        sm = F.mse_loss(f, target)
        lw = cfg["loss"]
        return lw["beta_lang"] * rl + lw["beta_obs"] * ro + lw["beta_kl"] * kl + sm + lw["beta_bal"] * torch.stack(bals).mean()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("config")
    ap.add_argument("--batches", default="32,128")
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--prior-k", type=int, default=8)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    cfg = json.load(open(args.config))
    model = Policy(cfg, args.prior_k, gen)
    model.train()
    n_params = sum(p.numel() for p in model.parameters())
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4, weight_decay=0.05)
    for b in [int(x) for x in args.batches.split(",")]:
        images = {c["name"]: torch.rand(b, 3, c["height"], c["width"]) for c in cfg["data"]["cameras"]}
        proprio = torch.randn(b, cfg["data"]["proprio_dim"])
        lang = torch.randn(b, cfg["text"]["dim"])
        actions = torch.rand(b, cfg["chunk"], cfg["data"]["action_dim"]) * 2 - 1
        times = []
        for i in range(args.warmup + args.steps):
            t0 = time.perf_counter()
            loss = model(images, proprio, lang, actions)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if i >= args.warmup:
                times.append(time.perf_counter() - t0)
        times.sort()
        print(json.dumps({"batch": b, "step_ms": 1e3 * times[len(times) // 2], "mean_ms": 1e3 * sum(times) / len(times), "params": n_params, "loss": float(loss)}))
        sys.stdout.flush()


if __name__ == "__main__":
    main()
