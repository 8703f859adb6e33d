# @package _global_
# Closed-loop active canonicalization (paper §3.6 Algorithm 1, §4.4 Fig. 6):
# every policy on every environment's hard cases with one trained model.
#   python -m pico_lab +experiment=active ckpt=PATH          # a checkpoint of task=train (PiCo-Sim)
#   python -m pico_lab +experiment=active                    # the detector and the passive rows are the
#       comparison sweep's jobs of this seed (active.detectors_from: outputs/reference/baselines, checkpoints are
#       not committed); with no such PiCo job it trains the default (PiCo, 800 steps) first, as that job would
#   python -m pico_lab +experiment=active active.num_cases=8 # a quick look
#   python -m pico_lab +experiment=active '~active.envs.replay'   # sim arm only
#   python -m pico_lab +experiment=active model=patchcore   # PatchCore (training-free) as the loop's detector;
#       each case's class selects its memory bank
#   passive baseline rows (any checkpoint of task=train: model=patchcore, dinomaly, rdpp, msflow, inpformer, pico, ...);
#   passive_models is empty, so each entry is a new key and needs the leading '+'; quote a path that holds
#   '=' or ',' (sweep job dirs do): '+active.passive_models.f="outputs/…/+ablation=f_no_stage1,seed=0/…"'
#   python -m pico_lab +experiment=active ckpt=PATH +active.passive_models.dinomaly=D.ckpt \
#       +active.passive_models.rdpp=R.ckpt +active.passive_models.msflow=M.ckpt +active.passive_models.inpformer=I.ckpt
# An environment that cannot make num_cases hard cases runs the balanced part of those it makes (e.g.
# "replay: 76 of 200 requested cases ...: only 38 normal hard cases were found"); one that makes none is
# recorded as not run; both are noted in active.md, run.md and metrics.json (envs), and the run goes on.
defaults:
  - /env@active.envs.sim_arm: sim_arm
  - /env@active.envs.replay: replay
  - /policy@active.policies.passive: passive
  - /policy@active.policies.paper: uncertainty_greedy          # Algorithm 1 as published (Eq. 7 U)
  - /policy@active.policies.paper_map: uncertainty_greedy      # the same loop with the scale-free U (below)
  - /policy@active.policies.evidence_seeking: evidence_seeking
  - /policy@active.policies.random: random
  - /policy@active.policies.coverage: coverage
  - /policy@active.policies.oracle: oracle
  - override /data: pico_sim
  - override /protocol: uniform   # as the comparison's jobs: with no ckpt, the detector trained first is the
  - override /model: pico         # comparison's PiCo job of the same seed (+experiment=baselines model=pico)
  - _self_

task: active
experiment_name: active
data:
  image_size: 224          # the ViT input size (PiCo's M2AD setting)
trainer:                   # only used when no ckpt is given (the default model is trained first)
  max_epochs: -1
  max_steps: 800           # the reference budget (README "Amendment (2026-12-15)"), as +experiment=baselines

active:
  num_cases: 200           # per environment; half defective, half normal; >= 200, 4x the paper's 50
                           # hard cases: an accuracy's 95 % interval is then at most +-7 points
  case_seed: 0             # fixes the cases (objects, lights, starting views) before any model runs
  cases_dir: ${paths.data_dir}/active_cases   # cache of generated cases (ground truth only)
  max_moves: 3             # T of Algorithm 1
  tau_quantile: 0.9        # tau = this quantile of U over the calibration cases' starting views (normal objects)
  false_positive_rate: 0.05  # every policy's threshold per budget: this FPR on its own normal calibration trajectories
  coverage_target: 0.9     # evidence protocol: stop once this share of the reachable surface is reliably seen
  calibration:             # normal objects that are not test objects (sim arm: a separate seed; replay: validation)
    num_cases: 200
    seed: 1                # must differ from case_seed
    rigs: null             # null: the hard-case rigs (env rigs); e.g. [I01,I10] calibrates under other lights
  uncertainty:             # the scale-free U: the detector's map over the object's pixels
    reduction: top         # mean | top (mean of the top_fraction largest values); fixed, never fitted on ground
                           # truth: top keeps a glare / shadow patch of a few % of the object at full weight
                           # where the mean dilutes it (pico_lab/active/calibration.py resolve_reduction);
                           # auto (configs of earlier runs) reads as top
    top_fraction: 0.1
  score_reference:         # every score standardised by the normal calibration starts of the same class and
    by: [category, rig]    # light (pico_lab/active/score_reference.py); a cell with < min_cases starts falls back
    min_cases: 5           # to fewer keys (class, then all); by: [] keeps the raw scores' decisions
  max_failed_moves: 3      # a case stops after this many failed (unreachable / unsettled) moves
  ceiling:                 # the pre-scan ceiling (pico_lab/active/ceiling.py): found of findable per policy
    tolerance: 1.0e-4      # a visited view above its pre-scan maximum by more than this (standardised units) is a violation
    max_violation_rate: 0.02   # more defective cases than this share with a violation: the run is invalid
    compare_with: [passive, random, coverage]   # exact McNemar p-values of every policy against these
  autocast: auto           # auto (as the model was trained) | bf16 | fp32
  batch_size: 16           # images per forward pass
  strip_cases: 4           # per-case strip images for the first cases of every policy
  passive_models: {}       # name: ckpt of other models deciding at the starting view (baselines; add with +)
  detectors_from: ["${paths.outputs_dir}/reference/baselines"]   # sweeps whose finished jobs give the default
                           # checkpoints: with no ckpt, the loop's detector is the job trained with this run's
                           # config (the comparison's job of this model and seed), else it is trained first;
  passive_defaults: [patchcore, dinomaly, rdpp, msflow, inpformer, pico]   # passive rows from those sweeps'
                           # jobs of this seed (a model not named in passive_models; the loop's own model skipped;
                           # one without a finished job with a checkpoint is noted in active.md and not run)
  caption: "Active canonicalization: accuracy (%) after k re-orientations with 95% Wilson intervals"
  policies:
    paper_map:
      uncertainty: map
