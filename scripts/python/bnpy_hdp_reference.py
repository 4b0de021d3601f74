#!/usr/bin/env python3
"""Reference values for TS-Stellar's skill level: bnpy's HDPTopicModel (DiagGauss) by memoVB.

Writes operators/knowledge/tests/bnpy_hdp_reference.json, the test vectors that
operators/knowledge/tests/bnpy_hdp_reference.rs checks the Rust HDP against.

Runs bnpy itself (GitHub bnpy/bnpy, commit ffc2242, exported without bnpy/datasets) as
operators/knowledge/tests/reference/README.md describes: a venv with that README's pins and two shims.

    mkdir -p ~/.cache/stellar/bnpy/src
    git -C <bnpy clone at ffc2242> archive HEAD -- . ':!bnpy/datasets' \
        | tar -x -C ~/.cache/stellar/bnpy/src
    python3 -m venv ~/.cache/stellar/bnpy/venv
    ~/.cache/stellar/bnpy/venv/bin/pip install -r operators/knowledge/tests/reference/bnpy_requirements.txt
    BNPY_SRC=~/.cache/stellar/bnpy/src ~/.cache/stellar/bnpy/venv/bin/python \
        scripts/python/bnpy_hdp_reference.py operators/knowledge/tests/bnpy_hdp_reference.json

(the JSON is shipped; the Rust test reads it and needs neither bnpy nor this script). Rerunning
it reproduces the JSON byte for byte here (checked).

The data (deterministic, no RNG; the DPMM reference's make_data style):
  T = 4 topics in D = 3 dimensions, G = 4 groups; group j holds N_PER = 20 points of topic
  j % T followed by 20 of topic (j + 1) % T. A running point counter n = 0, 1, ... over all
  points (group by group) gives
      centre_t = zeros(D); centre_t[t % D] = SPREAD * (1 + t // D)
      x_n[d]   = centre_t[d] + AMP * sin(0.7 * (n + 1) * (d + 1))
  with SPREAD = 3, AMP = 0.8.

The run, driven through bnpy's own objects (HModel, calc_local_params,
get_global_suff_stats, update_global_params, calc_evidence, SuffStatBag.mergeComps and
the merge planner MPlanner.selectCandidateMergePairs), in the order MemoVBMovesAlg runs them:
  - HDPTopicModel(gamma = 5, alpha = 0.5) (TS-Stellar: gamma0 = 5, alpha = 0.5),
    DiagGauss(sF = 1e-5, kappa = 1e-4, nu = D + 2, ECovMat = eye, MMat = zero);
  - initial responsibilities, KINIT = 5 columns: every row 0.3 / 4 and 0.7 at column t (the
    point's topic), except points of topic 0 with odd n, whose 0.7 is at column 4 (so topic 0
    starts split in two and a merge has work); initLPFromResp, summary, global step;
  - memoVB: one batch per group (as TS-Stellar keeps one group per task); for every batch the
    local step (initDocTopicCountLP = setDocProbsToEGlobalProbs, memoVB's default;
    nCoordAscentItersLP = 100, convThrLP = 1e-3), SS = SS - SS_old[b] + SS_new[b], global
    step, ELBO;
  - merges: pairs planned at the start of lap MERGE_LAP by bnpy's planner (total_size ranking,
    at most 5 pairs per component: moves.conf), their merge terms tracked by every batch's
    summary during that lap, evaluated at its end as MemoVBMovesAlg.runMoves_Merge does
    (accept when the ELBO does not drop by more than 1e-6 per N*D), old batch summaries
    fast-forwarded through the accepted merges;
  - the global step on the sticks is bnpy's: omega fixed at make_initomega, rho by
    OptimizerRhoOmegaBetter.find_optimum_multiple_tries (L-BFGS-B on negL_rho in
    c = logit(rho), warm-started from the previous rho). Its answer stops at a relative
    f reduction of 1e4 * eps, which leaves rho ~1e-6 off the optimum; so that any exact
    optimiser can be checked against it, the answer is then polished by Newton steps on
    bnpy's own objective and gradient (negL_rho) until max |dnegL/dc| < 1e-12 (recorded
    as grad_inf). The values are therefore the optimum of bnpy's objective.
  - the first lap adds every batch before the first global step (bnpy's
    doFullPassBeforeMstep = 1): with one global step per batch from the start, the first
    batch alone empties the components it does not use, and their prior (sF = 1e-5,
    kappa = 1e-4) never wins a point back.
"""
import inspect
import json
import os
import sys

import numpy as np

np.float = float
np.int = int
if not hasattr(inspect, "getargspec"):
    inspect.getargspec = lambda f: tuple(inspect.getfullargspec(f))[:4]
sys.path.insert(0, os.environ.get("BNPY_SRC", os.path.expanduser("~/.cache/stellar/bnpy/src")))

import bnpy  # noqa: E402
from bnpy.allocmodel.topics import OptimizerRhoOmegaBetter as Opt  # noqa: E402
from bnpy.mergemove import MPlanner  # noqa: E402
from bnpy.learnalg.MemoVBMovesAlg import ELBO_GAP_ACCEPT_TOL  # noqa: E402

D, T, G, N_PER = 3, 4, 4, 20
SPREAD, AMP = 3.0, 0.8
KINIT = 5
GAMMA, ALPHA, SF, KAPPA = 5.0, 0.5, 1e-5, 1e-4
LAPS, MERGE_LAP = 6, 3
LP_KW = dict(
    initDocTopicCountLP="setDocProbsToEGlobalProbs",
    nCoordAscentItersLP=100,
    convThrLP=1e-3,
    restartLP=0,
)

_orig_multiple_tries = Opt.find_optimum_multiple_tries
GRAD_LOG = []


def _grad_c(c, kw, omega):
    rho = 1.0 / (1.0 + np.exp(-c))
    f, g = Opt.negL_rho(rho=rho, omega=omega, **kw)
    return f, g * rho * (1 - rho)


def polish(rho, omega, kw):
    """Newton's method on bnpy's own objective negL_rho in c = logit(rho) (bnpy's
    parametrisation), Hessian by central differences of bnpy's analytic gradient, with a
    backtracking line search: from L-BFGS-B's answer to the optimum's last digits."""
    c = np.log(rho) - np.log1p(-rho)
    f, g = _grad_c(c, kw, omega)
    for _ in range(100):
        if np.max(np.abs(g)) < 1e-12:
            break
        K = c.size
        H = np.zeros((K, K))
        for i in range(K):
            h = 1e-5 * max(1.0, abs(c[i]))
            e = np.zeros(K)
            e[i] = h
            H[:, i] = (_grad_c(c + e, kw, omega)[1] - _grad_c(c - e, kw, omega)[1]) / (2 * h)
        H = 0.5 * (H + H.T)
        try:
            step = -np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            step = -g
        if np.dot(step, g) >= 0:
            step = -g
        t = 1.0
        while t > 1e-12:
            f2, g2 = _grad_c(c + t * step, kw, omega)
            if f2 <= f:
                break
            t *= 0.5
        if t <= 1e-12:
            break
        c, f, g = c + t * step, f2, g2
    return 1.0 / (1.0 + np.exp(-c)), float(np.max(np.abs(g)))


def tight_multiple_tries(**kwargs):
    rho, omega, f, info = _orig_multiple_tries(**kwargs)
    kw = dict(kwargs)
    for k in ("initrho", "initomega", "do_grad_omega", "Log", "factrList"):
        kw.pop(k, None)
    rho, gmax = polish(rho, omega, kw)
    GRAD_LOG.append(gmax)
    return rho, omega, f, info


Opt.find_optimum_multiple_tries = tight_multiple_tries


def make_data():
    X, topic, group, running = [], [], [], []
    n = 0
    for j in range(G):
        for t in (j % T, (j + 1) % T):
            centre = np.zeros(D)
            centre[t % D] = SPREAD * (1 + t // D)
            for _ in range(N_PER):
                X.append([centre[d] + AMP * np.sin(0.7 * (n + 1) * (d + 1)) for d in range(D)])
                topic.append(t)
                group.append(j)
                running.append(n)
                n += 1
    return np.asarray(X), np.asarray(topic), np.asarray(group), np.asarray(running)


def init_resp(topic, running):
    R = np.full((topic.size, KINIT), 0.3 / (KINIT - 1))
    for i, (t, n) in enumerate(zip(topic, running)):
        col = 4 if (t == 0 and n % 2 == 1) else t
        R[i, col] = 0.7
    return R


def elbo_terms(hmodel, SS):
    a = hmodel.allocModel.calc_evidence(None, SS, None, todict=1)
    ldata = hmodel.obsModel.calc_evidence(None, SS, None)
    alloc_keys = ("Lalloc", "Lslack", "LcDtheta", "Lentropy")
    out = {k: float(a[k]) for k in alloc_keys}
    out["Ldata"] = float(ldata)
    out["total"] = float(sum(out[k] for k in alloc_keys) + ldata)
    out["total_via_hmodel"] = float(hmodel.calc_evidence(SS=SS) * hmodel.obsModel.getDatasetScale(SS))
    return out


def state(hmodel, SS):
    am = hmodel.allocModel
    post = hmodel.obsModel.Post
    return dict(
        K=int(SS.K),
        N_k=SS.N.tolist(),
        rho=am.rho.tolist(),
        omega=am.omega.tolist(),
        Ebeta=am.E_beta().tolist(),
        sumLogPi=SS.sumLogPi.tolist(),
        sumLogPiRemVec=SS.sumLogPiRemVec.tolist(),
        gammalnTheta=SS.getELBOTerm("gammalnTheta").tolist(),
        slackTheta=SS.getELBOTerm("slackTheta").tolist(),
        Hresp=np.asarray(SS.getELBOTerm("Hresp")).tolist(),
        post_m=post.m.tolist(),
        post_beta=post.beta.tolist(),
        post_nu=post.nu.tolist(),
        post_kappa=post.kappa.tolist(),
        elbo=elbo_terms(hmodel, SS),
    )


def main(out_path):
    X, topic, group, running = make_data()
    doc_range = np.asarray([0] + [int(np.sum(group <= j)) for j in range(G)])
    Data = bnpy.data.GroupXData(X=X, doc_range=doc_range)
    batches = [
        bnpy.data.GroupXData(X=X[doc_range[j]:doc_range[j + 1]],
                             doc_range=np.asarray([0, doc_range[j + 1] - doc_range[j]]))
        for j in range(G)]
    hmodel = bnpy.HModel.CreateEntireModel(
        "moVB", "HDPTopicModel", "DiagGauss",
        dict(gamma=GAMMA, alpha=ALPHA),
        dict(sF=SF, ECovMat="eye", kappa=KAPPA, nu=0, MMat="zero"),
        Data)

    # Initialisation from fixed responsibilities.
    LP = hmodel.allocModel.initLPFromResp(Data, dict(resp=init_resp(topic, running)))
    SS = hmodel.get_global_suff_stats(Data, LP, doPrecompEntropy=1, doTrackTruncationGrowth=1)
    hmodel.update_global_params(SS)
    init = state(hmodel, SS)
    init["grad_inf"] = GRAD_LOG[-1]

    # memoVB: batch summaries start empty (the first lap adds every batch).
    SSmemory = dict()
    laps = []
    for lap in range(1, LAPS + 1):
        plan = None
        if lap == MERGE_LAP:
            plan = MPlanner.selectCandidateMergePairs(
                hmodel, SS, MovePlans=dict(), MoveRecordsByUID=dict(), lapFrac=lap - 1,
                m_maxNumPairsContainingComp=5,
                m_pair_ranking_procedure="total_size",
                m_pair_ranking_direction="descending")
        batch_records = []
        lap_lps = []
        for b, Db in enumerate(batches):
            kw = dict(LP_KW)
            LPb = hmodel.calc_local_params(Db, None, **kw)
            extra = dict()
            if plan is not None:
                extra = dict(mPairIDs=plan["mPairIDs"], doPrecompMergeEntropy=1)
            SSb = hmodel.get_global_suff_stats(
                Db, LPb, doPrecompEntropy=1, doTrackTruncationGrowth=1, **extra)
            if plan is not None:
                SSb.setMergeUIDPairs(plan["m_UIDPairs"])
            if SS is not None and lap > 1:
                SSb.setUIDs(SS.uids)
            if lap == 1:
                # First lap (doFullPassBeforeMstep): every batch's local step under the
                # initial model, summed; one global step once all are in.
                SS = SSb.copy() if b == 0 else SS + SSb
                if b == len(batches) - 1:
                    hmodel.update_global_params(SS)
            else:
                SS -= SSmemory[b]
                SS += SSb
                hmodel.update_global_params(SS)
            SSmemory[b] = SSb
            lap_lps.append(LPb)
            batch_records.append(dict(
                batch=b,
                DocTopicCount=LPb["DocTopicCount"].tolist(),
                lp_iters=int(LPb["Info"]["iter"][0]),
                lp_maxdiff=float(LPb["Info"]["maxDiff"][0]),
                rho=hmodel.allocModel.rho.tolist(),
                omega=hmodel.allocModel.omega.tolist(),
                grad_inf=GRAD_LOG[-1],
                elbo_total=elbo_terms(hmodel, SS)["total"],
            ))
        rec = dict(lap=lap, batches=batch_records, after_lap=state(hmodel, SS))
        resp = np.vstack([lp["resp"] for lp in lap_lps])
        rec["resp_rows_0_1_last"] = [resp[0].tolist(), resp[1].tolist(), resp[-1].tolist()]
        if plan is not None:
            rec["merge"] = run_merges(hmodel, SS, SSmemory, plan, Data)
            hmodel, SS = rec["merge"].pop("_hmodel"), rec["merge"].pop("_SS")
            rec["after_merge"] = state(hmodel, SS)
        laps.append(rec)

    out = dict(
        source="bnpy commit ffc2242 (GitHub bnpy/bnpy), HDPTopicModel + DiagGauss, memoVB "
               "driven by scripts/python/bnpy_hdp_reference.py",
        data=dict(D=D, T=T, G=G, N_PER=N_PER, SPREAD=SPREAD, AMP=AMP,
                  doc_range=doc_range.tolist()),
        settings=dict(gamma=GAMMA, alpha=ALPHA, sF=SF, kappa=KAPPA, nu=D + 2, KINIT=KINIT,
                      laps=LAPS, merge_lap=MERGE_LAP, nCoordAscentItersLP=100,
                      convThrLP=1e-3, elbo_gap_accept_tol=ELBO_GAP_ACCEPT_TOL),
        init=init,
        laps=laps,
    )
    with open(out_path, "w") as f:
        json.dump(out, f, indent=1)


def run_merges(hmodel, SS, SSmemory, plan, Data):
    """MemoVBMovesAlg.runMoves_Merge, for the planned pairs, plus fast-forwarding every stored
    batch summary through the accepted merges (loadBatchAndFastForward)."""
    loss = -1 * hmodel.calc_evidence(SS=SS)
    accepted_uids = set()
    trials = []
    accepted = []
    for uidA, uidB in plan["m_UIDPairs"]:
        if uidA in accepted_uids or uidB in accepted_uids:
            trials.append(dict(pair=[int(uidA), int(uidB)], skipped=True))
            continue
        propSS = SS.copy()
        propSS.mergeComps(uidA=uidA, uidB=uidB)
        propModel = hmodel.copy()
        propModel.update_global_params(propSS)
        proploss = -1 * propModel.calc_evidence(SS=propSS)
        ok = bool(proploss < loss + ELBO_GAP_ACCEPT_TOL)
        trials.append(dict(pair=[int(uidA), int(uidB)], skipped=False,
                           prop_elbo_total=elbo_terms(propModel, propSS)["total"],
                           prop_rho=propModel.allocModel.rho.tolist(),
                           grad_inf=GRAD_LOG[-1], accepted=ok))
        if ok:
            accepted_uids.update([uidA, uidB])
            accepted.append((uidA, uidB))
            SS, hmodel, loss = propSS, propModel, proploss
    for b in SSmemory:
        for uidA, uidB in accepted:
            SSmemory[b].mergeComps(uidA=uidA, uidB=uidB)
        SSmemory[b].removeMergeTerms()
    SS.removeMergeTerms()
    return dict(pairs=[[int(a), int(b)] for a, b in plan["m_UIDPairs"]],
                trials=trials, _hmodel=hmodel, _SS=SS)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "bnpy_hdp_reference.json")
