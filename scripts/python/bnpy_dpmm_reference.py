#!/usr/bin/env python3
"""Reference values for T-Stellar's knowledge space: bnpy's DPMixtureModel by full-batch VB.

Writes operators/knowledge/tests/bnpy_dpmm_reference.json, the test vectors that
operators/knowledge/tests/bnpy_reference.rs checks the Rust DPMM variational updates against
(operators/knowledge/tests/reference/README.md describes the data, the run and the fields).

Runs bnpy itself (GitHub bnpy/bnpy, commit ffc2242, exported without bnpy/datasets) as
operators/knowledge/tests/reference/README.md describes: a venv with that README's pins and two shims.

    mkdir -p ~/.cache/stellar/bnpy/src
    git -C <bnpy clone at ffc2242> archive HEAD -- . ':!bnpy/datasets' \
        | tar -x -C ~/.cache/stellar/bnpy/src
    python3 -m venv ~/.cache/stellar/bnpy/venv
    ~/.cache/stellar/bnpy/venv/bin/pip install -r operators/knowledge/tests/reference/bnpy_requirements.txt
    BNPY_SRC=~/.cache/stellar/bnpy/src ~/.cache/stellar/bnpy/venv/bin/python \
        scripts/python/bnpy_dpmm_reference.py operators/knowledge/tests/bnpy_dpmm_reference.json

(the JSON is shipped; the Rust test reads it and needs neither bnpy nor this script). Rerunning
it reproduces the JSON byte for byte here (checked), provided numpy's OpenBLAS runs its
SkylakeX kernels, as it did where the JSON was first made: the summaries (resp.T @ X) and the
local step's products go through OpenBLAS, whose kernels differ in their last bits. The
OpenBLAS bundled with numpy 1.26.4 (0.3.23.dev) does not recognise every AVX-512 CPU and
falls back to its Prescott kernels (these machines: Xeon with avx512_fp16); the values then
drift by ~1e-11 relative over the ten iterations (still far inside the tests' 1e-9). So on a
CPU with AVX-512 this script sets OPENBLAS_CORETYPE=SkylakeX before numpy loads, unless
OPENBLAS_CORETYPE is already set; it reports the kernel in use on stderr.

The data (deterministic, no RNG), make_data(D, K, N_PER, spread=1, amp=0.8): points emitted
cluster by cluster, k = 0..K-1, N_PER points each, with a running point counter n = 0, 1, ...
over all points:
    centre_k = zeros(D); centre_k[k % D] = spread * (1 + k // D)
    x_n[d]   = centre_k[d] + amp * sin(0.7 * (n + 1) * (d + 1))

The run, driven through bnpy's own objects (HModel.CreateEntireModel, get_global_suff_stats,
update_global_params, calc_evidence, calc_local_params), in the order VBAlg runs them:
  - DPMixtureModel(gamma1 = 1, gamma0 as in the case), observation model DiagGauss
    (Normal-Gamma) or Gauss (Normal-Wishart) with sF as in the case, ECovMat = eye,
    kappa = 1e-4, nu = 0 (bnpy raises it to D + 2), MMat = zero; so beta0 = sF * (nu0 - 2)
    (DiagGauss) and B0 = sF * I * (nu0 - D - 1) (Gauss);
  - initial responsibilities with KINIT columns (KINIT = K unless the case says otherwise):
    every row 0.3 / (KINIT - 1), and 0.7 at column (true cluster % KINIT); all ones if
    KINIT = 1;
  - ITERS = 11 iterations (iter 0..10), each: summary statistics from the responsibilities
    (doPrecompEntropy) -> global step -> ELBO -> local step (the responsibilities of the
    next iteration). No births, merges or deletes.

The fields, per iteration: N_k, eta1, eta0, Elogbeta (after the global step);
ELBO_normalized = HModel.calc_evidence (bnpy's ELBO divided by its dataset scale
sum(N_k) * D; bnpy reports -ELBO_normalized as the loss); ELBO_raw = ELBO_normalized * N * D;
Ldata_raw, Lalloc_raw, Lentropy_raw = HModel.calc_evidence(todict=1)'s Ldata, Lalloc,
Lentropy times N * D; post_nu, post_kappa, post_m0 (posterior mean of component 0),
post_beta0 (DiagGauss only, component 0); resp_next_rows_0_1_last: rows 0, 1 and N-1 of the
responsibilities from the local step that follows this iteration's global step.
"""
import inspect
import json
import os
import sys


def _pin_openblas_kernel():
    """Use OpenBLAS's SkylakeX kernels on AVX-512 CPUs (see the docstring). Must run before
    numpy is imported: OpenBLAS reads OPENBLAS_CORETYPE when it loads."""
    if "OPENBLAS_CORETYPE" in os.environ:
        return
    try:
        with open("/proc/cpuinfo") as f:
            flags = f.read()
    except OSError:
        return
    if " avx512f" in flags:
        os.environ["OPENBLAS_CORETYPE"] = "SkylakeX"


_pin_openblas_kernel()

import numpy as np  # noqa: E402

np.float = float
np.int = int
if not hasattr(inspect, "getargspec"):
    inspect.getargspec = lambda f: tuple(inspect.getfullargspec(f))[:4]
sys.path.insert(0, os.environ.get("BNPY_SRC", os.path.expanduser("~/.cache/stellar/bnpy/src")))

import bnpy  # noqa: E402

GAMMA1, KAPPA = 1.0, 1e-4
SPREAD, AMP = 1.0, 0.8
ITERS = 11

# (case name, obsModel, D, K_true, N_PER, gamma0, sF, KINIT or None for K_true)
CASES = [
    ("diag3d_K5_g5_sF0.5", "DiagGauss", 3, 5, 12, 5.0, 0.5, None),
    ("diag10d_K6_g5_sF1e-3", "DiagGauss", 10, 6, 15, 5.0, 1e-3, None),
    ("gauss3d_K4_g2_sF0.2", "Gauss", 3, 4, 15, 2.0, 0.2, None),
    ("diag10d_K6init3_g5_sF1e-5", "DiagGauss", 10, 6, 15, 5.0, 1e-5, 3),
]


def make_data(D, K, N_per, spread=SPREAD, amp=AMP):
    X, z = [], []
    n = 0
    for k in range(K):
        centre = np.zeros(D)
        centre[k % D] = spread * (1 + k // D)
        for _ in range(N_per):
            X.append([centre[d] + amp * np.sin(0.7 * (n + 1) * (d + 1)) for d in range(D)])
            z.append(k)
            n += 1
    return np.asarray(X), np.asarray(z)


def init_resp(z, Kinit):
    if Kinit == 1:
        return np.ones((z.size, 1))
    R = np.full((z.size, Kinit), 0.3 / (Kinit - 1))
    R[np.arange(z.size), z % Kinit] = 0.7
    return R


def run_case(name, obs, D, K, N_per, gamma0, sF, Kinit):
    Kinit = K if Kinit is None else Kinit
    X, z = make_data(D, K, N_per)
    N = X.shape[0]
    Data = bnpy.data.XData(X=X)
    hmodel = bnpy.HModel.CreateEntireModel(
        "VB", "DPMixtureModel", obs,
        dict(gamma1=GAMMA1, gamma0=gamma0),
        dict(sF=sF, ECovMat="eye", kappa=KAPPA, nu=0, MMat="zero"),
        Data)
    prior = hmodel.obsModel.Prior
    LP = dict(resp=init_resp(z, Kinit))
    iters = []
    for it in range(ITERS):
        SS = hmodel.get_global_suff_stats(Data, LP, doPrecompEntropy=1)
        hmodel.update_global_params(SS)
        am = hmodel.allocModel
        post = hmodel.obsModel.Post
        elbo = hmodel.calc_evidence(Data, SS, LP)
        terms = hmodel.calc_evidence(Data, SS, LP, todict=1)
        rec = dict(
            iter=it,
            N_k=SS.N.tolist(),
            eta1=am.eta1.tolist(),
            eta0=am.eta0.tolist(),
            Elogbeta=am.Elogbeta.tolist(),
            ELBO_normalized=float(elbo),
            ELBO_raw=float(elbo * (N * D)),
            Ldata_raw=float(terms["Ldata"] * (N * D)),
            Lalloc_raw=float(terms["Lalloc"] * (N * D)),
            Lentropy_raw=float(terms["Lentropy"] * (N * D)),
            post_nu=post.nu.tolist(),
            post_kappa=post.kappa.tolist(),
            post_m0=post.m[0].tolist(),
        )
        if obs == "DiagGauss":
            rec["post_beta0"] = post.beta[0].tolist()
        LP = hmodel.calc_local_params(Data)
        resp = LP["resp"]
        rec["resp_next_rows_0_1_last"] = [resp[0].tolist(), resp[1].tolist(), resp[-1].tolist()]
        iters.append(rec)
    return dict(
        case=name, obs=obs, D=D, K_true=K, N=N, gamma1=GAMMA1, gamma0=gamma0, sF=sF,
        kappa=KAPPA, prior=dict(nu=float(prior.nu), kappa=float(prior.kappa)),
        iters=iters)


def main(out_path):
    try:
        import threadpoolctl
        arch = [i.get("architecture") for i in threadpoolctl.threadpool_info()
                if i.get("internal_api") == "openblas"]
        print("OpenBLAS kernels: %s" % arch, file=sys.stderr)
    except ImportError:
        pass
    cases = [run_case(*c) for c in CASES]
    with open(out_path, "w") as f:
        json.dump(cases, f, indent=1)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else os.path.join(
        os.path.dirname(os.path.abspath(__file__)),
        "../../operators/knowledge/tests/bnpy_dpmm_reference.json"))
