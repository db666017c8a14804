# The shipped model's training stages, oldest first: what each trained from, on which data,
# for how many steps, with which command, and the figure files in docs/model/ that measure it.
# scripts/model_card.py reads this file (yaml.safe_load) and writes the model card's stage
# table from it and from those files; `python scripts/model_card.py --commands N` prints
# stage N's commands. test/test_model_card.py holds the card to it.
#
# Per stage: `val`/`seed777` name `maptr-eval --json` files (fp32); `compare` names the pair
# `<compare>_val.json` / `<compare>_seed777.json` of `maptr-compare --json` against the model
# shipped at the time (the ship rule's measurement; its new run gives the stage's mAP);
# `train480` the same evaluation on the first 480 training samples; `gain_over: compare`
# measures the gain against the comparison's reference (measured on the same machine) instead
# of the row above; `steps_since_above` where the stage started past the row above's
# checkpoint; `in_line: false` for a stage this file does not descend from; `line_steps` and
# `line_hours` where the row's figures are for an epoch before the stage's end.

data:  # the synthetic dataset roots the commands name
  DATA: maptr-synth --out DATA --scenes 140 --val-scenes 12 --seed 2026 --image-scale 0.2
  DATA2027: maptr-synth --out DATA2027 --scenes 140 --val-scenes 0 --seed 2027 --image-scale 0.2
  DATA2028: maptr-synth --out DATA2028 --scenes 140 --val-scenes 0 --seed 2028 --image-scale 0.2
  DATA2029: maptr-synth --out DATA2029 --scenes 100 --val-scenes 0 --seed 2029 --image-scale 0.2
  DATA2030: maptr-synth --out DATA2030 --scenes 140 --val-scenes 0 --seed 2030 --image-scale 0.2
  DATA2031: maptr-synth --out DATA2031 --scenes 140 --val-scenes 0 --seed 2031 --image-scale 0.2 --workers 2
  DATA777: maptr-synth --out DATA777 --scenes 15 --val-scenes 15 --seed 777 --image-scale 0.2
  DATA777F: maptr-synth --out DATA777F --scenes 15 --val-scenes 15 --seed 777 --image-scale 1.0 --workers 2
  DATAF9110: maptr-synth --out DATAF9110 --scenes 8 --val-scenes 0 --seed 9110 --image-scale 1.0
  DATAF9111: maptr-synth --out DATAF9111 --scenes 8 --val-scenes 0 --seed 9111 --image-scale 1.0
  DATAF9112: maptr-synth --out DATAF9112 --scenes 8 --val-scenes 0 --seed 9112 --image-scale 1.0
  DATAF9113: maptr-synth --out DATAF9113 --scenes 8 --val-scenes 0 --seed 9113 --image-scale 1.0
  DATAF9114: maptr-synth --out DATAF9114 --scenes 8 --val-scenes 0 --seed 9114 --image-scale 1.0
  DATAF9115: maptr-synth --out DATAF9115 --scenes 8 --val-scenes 0 --seed 9115 --image-scale 1.0
  DATAF9116: maptr-synth --out DATAF9116 --scenes 8 --val-scenes 0 --seed 9116 --image-scale 1.0
  DATAF9117: maptr-synth --out DATAF9117 --scenes 8 --val-scenes 0 --seed 9117 --image-scale 1.0
  DATAF9118: maptr-synth --out DATAF9118 --scenes 8 --val-scenes 0 --seed 9118 --image-scale 1.0
  DATAF9119: maptr-synth --out DATAF9119 --scenes 8 --val-scenes 0 --seed 9119 --image-scale 1.0
  DATAF9120: maptr-synth --out DATAF9120 --scenes 8 --val-scenes 0 --seed 9120 --image-scale 1.0
  DATAF9121: maptr-synth --out DATAF9121 --scenes 8 --val-scenes 0 --seed 9121 --image-scale 1.0

stages:
  - stage: 1
    name: "1 (the first model)"
    shipped: true
    machine: "EPYC"
    from: "random backbone"
    data: [DATA]
    scenes: 128
    steps: 5120
    hours: "1.6"
    val: "first_model_val_fp32"
    seed777: "first_model_seed777_fp32"
    commands:
      - "maptr-train --config small --dataroot DATA --version v1.0-synth --out RUN1 --lr 2e-3 --backbone-lr-mult 1.0 --warmup-steps 300 --batch-size 4 --workers 1 --epochs 4 --seed 0"
    notes: >-
      (command above) (AdamW, cosine schedule, permutation-equivalent modelling, loss weights 2 /
      5 / 0.005): 4 epochs, 5120 steps, 97 minutes
  - stage: 2
    name: "2, epoch 7"
    shipped: true
    machine: "EPYC"
    from: "stage 1"
    data: [DATA]
    scenes: 128
    steps: 8960
    hours: "4.76 (all 10 240 steps)"
    line_steps: 10240
    line_hours: 4.76
    val: "stage2_val_fp32"
    seed777: "stage2_seed777_fp32"
    commands:
      - "maptr-train --config small --dataroot DATA --version v1.0-synth --out RUN --init-weights STAGE1.pt --lr 1e-3 --backbone-lr-mult 1.0 --warmup-steps 200 --batch-size 4 --workers 1 --epochs 8 --seed 1 --bev-seg-weight 1 --pv-seg-weight 2 --depth-weight 3 --keep-every 1"
    notes: >-
      from stage 1 with the three dense heads of MapTRv2 (docs/training.md): (command above)
      (`--keep-every 1` keeps `RUN/epoch_008.pt`, stage 3's start); `STAGE1.pt` is the stage-1
      model (this file before commit f09a064: `git show 8dcc71f:models/maptr_default.pt`); all 8
      epochs (10 240 steps; the model shipped was its epoch 7)
  - stage: 3
    name: "3"
    shipped: true
    machine: "EPYC"
    from: "stage 2's epoch 8"
    data: [DATA]
    scenes: 128
    steps: 3840
    hours: "1.84"
    steps_since_above: 5120
    compare: "stage3_compare"
    commands:
      - "maptr-train --config small --dataroot DATA --version v1.0-synth --out RUN3 --init-weights RUN/epoch_008.pt --lr 5e-4 --backbone-lr-mult 1.0 --warmup-steps 100 --batch-size 4 --workers 1 --epochs 3 --seed 2 --bev-seg-weight 1 --pv-seg-weight 2 --depth-weight 3"
    notes: >-
      from stage 2's last checkpoint (epoch 8), the same heads and data, a new, shorter cosine
      schedule at half stage 2's peak: (command above); its last checkpoint (3840 steps),
      released, was shipped
  - stage: 4
    name: "4"
    shipped: true
    machine: "EPYC"
    from: "stage 3's file (dense heads fresh)"
    data: [DATA]
    scenes: 128
    steps: 2560
    hours: "1.21"
    compare: "stage4_compare"
    commands:
      - "maptr-train --config small --dataroot DATA --version v1.0-synth --out RUN4 --init-weights STAGE3.pt --lr 5e-4 --backbone-lr-mult 1.0 --warmup-steps 100 --batch-size 4 --workers 1 --epochs 2 --seed 3 --bev-seg-weight 1 --pv-seg-weight 2 --depth-weight 3 --keep-every 1"
    notes: >-
      from the released stage-3 model (`git show 1b8e404:models/maptr_default.pt > STAGE3.pt`: its
      fp16 weights; the dense heads, which the release drops, start fresh), the same heads and
      data, a new 2-epoch cosine schedule at stage 3's peak: (command above); its last checkpoint
      (2560 steps), released, was shipped
  - stage: 5
    name: "5"
    shipped: true
    machine: "EPYC"
    from: "stage 4"
    data: [DATA]
    scenes: 128
    steps: 5120
    hours: "2.10"
    compare: "stage5_compare"
    commands:
      - "maptr-train --config small --dataroot DATA --version v1.0-synth --out RUN5 --init-weights RUN4/last.pt --lr 4e-4 --backbone-lr-mult 1.0 --warmup-steps 100 --batch-size 4 --workers 1 --epochs 4 --seed 4 --bev-seg-weight 1 --pv-seg-weight 2 --depth-weight 3 --keep-every 1 --ckpt-every 100"
    notes: >-
      from stage 4's last checkpoint (`RUN4/last.pt`, with its dense heads), the same heads and
      data, a longer 4-epoch cosine schedule: (command above); its last checkpoint (5120 steps),
      released, was shipped
  - stage: 6
    name: "6, epoch 5"
    shipped: true
    machine: "EPYC"
    from: "stage 5"
    data: [DATA]
    scenes: 128
    steps: 6400
    hours: "3.62 (all 7680 steps)"
    line_steps: 7680
    line_hours: 3.62
    compare: "stage6_compare"
    commands:
      - "maptr-train --config small --dataroot DATA --version v1.0-synth --out RUN6 --init-weights RUN5/last.pt --lr 3e-4 --backbone-lr-mult 1.0 --warmup-steps 100 --batch-size 4 --workers 1 --epochs 6 --seed 5 --bev-seg-weight 1 --pv-seg-weight 2 --depth-weight 3 --keep-every 1 --ckpt-every 100"
    notes: >-
      from stage 5's last checkpoint (`RUN5/last.pt`, with its dense heads), the same heads and
      data, a 6-epoch cosine schedule at 3e-4: (command above); its epoch 5 (`RUN6/epoch_005.pt`,
      6400 of the schedule's 7680 steps), released, was shipped; the sixth epoch ran on, to
      `RUN6/last.pt` (7680 steps)
  - stage: 7
    name: "7 (not shipped)"
    shipped: false
    in_line: true
    machine: "EPYC"
    from: "stage 6's last epoch"
    data: [DATA]
    scenes: 128
    steps: 3840
    hours: "1.58"
    steps_since_above: 5120
    compare: "stage7_candidate_compare"
    train480: "stage7_candidate_train480_fp32"
    commands:
      - "maptr-train --config small --dataroot DATA --version v1.0-synth --out RUN7 --init-weights RUN6/last.pt --lr 2e-4 --backbone-lr-mult 1.0 --warmup-steps 100 --batch-size 4 --workers 1 --epochs 3 --seed 6 --bev-seg-weight 1 --pv-seg-weight 2 --depth-weight 3 --keep-every 1 --ckpt-every 100"
    notes: >-
      from stage 6's last checkpoint, the same heads and data, a short 3-epoch cosine schedule at
      2e-4: (command above) (3840 steps; measured and not shipped on its own)
  - stage: 8
    name: "8"
    shipped: true
    machine: "EPYC"
    from: "stage 7"
    data: [DATA, DATA2027]
    scenes: 268
    steps: 3200
    hours: "1.38"
    compare: "stage8_compare"
    train480: "stage8_train480_fp32"
    commands:
      - "maptr-train --config small --dataroot DATA --extra-train-root DATA2027 --version v1.0-synth --out RUN8 --init-weights RUN7/last.pt --lr 2e-4 --backbone-lr-mult 1.0 --warmup-steps 100 --batch-size 4 --workers 1 --max-steps 3200 --seed 8 --bev-seg-weight 1 --pv-seg-weight 2 --depth-weight 3 --keep-every 1 --ckpt-every 100"
    notes: >-
      from stage 7's last checkpoint (`RUN7/last.pt`, with its dense heads), the same heads, the
      training scenes of DATA and DATA2027 (268 scenes, 10 720 samples, 2680 steps per epoch), a
      cosine schedule of 3200 steps at 2e-4: (command above); its last checkpoint (`RUN8/last.pt`,
      step 3200), released, was shipped
  - stage: 9
    name: "9"
    shipped: true
    machine: "EPYC"
    from: "stage 8"
    data: [DATA, DATA2027, DATA2028]
    scenes: 408
    steps: 4080
    hours: "1.73"
    compare: "stage9_compare"
    train480: "stage9_train480_fp32"
    commands:
      - "maptr-train --config small --dataroot DATA --extra-train-root DATA2027 --extra-train-root DATA2028 --version v1.0-synth --out RUN9 --init-weights RUN8/last.pt --lr 2e-4 --backbone-lr-mult 1.0 --warmup-steps 100 --batch-size 4 --workers 1 --max-steps 4080 --seed 9 --bev-seg-weight 1 --pv-seg-weight 2 --depth-weight 3 --keep-every 1 --ckpt-every 100"
    notes: >-
      from stage 8's last checkpoint (`RUN8/last.pt`, with its dense heads), the same heads, the
      training scenes of DATA, DATA2027 and DATA2028 (408 scenes, 16 320 samples, 4080 steps per
      epoch), one epoch's cosine schedule at 2e-4: (command above); its last checkpoint
      (`RUN9/last.pt`, step 4080), released, was shipped (`git show
      64d9a40:models/maptr_default.pt`)
  - stage: 10
    name: "10 (not shipped)"
    shipped: false
    in_line: true
    machine: "Xeon"
    from: "stage 9's file (dense heads fresh)"
    data: [DATA, DATA2029]
    scenes: 228
    steps: 2000
    hours: "1.12"
    compare: "stage10_candidate_compare"
    gain_over: "compare"
    train480: "stage10_candidate_train480_fp32"
    commands:
      - "maptr-train --config small --dataroot DATA --extra-train-root DATA2029 --version v1.0-synth --out RUN10 --init-weights models/maptr_default.pt --lr 2e-4 --backbone-lr-mult 1.0 --warmup-steps 100 --batch-size 4 --workers 1 --max-steps 2000 --seed 10 --bev-seg-weight 1 --pv-seg-weight 2 --depth-weight 3 --keep-every 1 --ckpt-every 100"
    notes: >-
      on another machine (2-core Intel Xeon, AVX-512 without AMX or bf16; DATA2027 and DATA2028
      were not regenerated there), from the stage-9 file (then `models/maptr_default.pt`: its fp16
      weights; the dense heads start fresh), the training scenes of DATA and of `maptr-synth --out
      DATA2029 --scenes 100 --val-scenes 0 --seed 2029 --image-scale 0.2` (228 scenes, 9120
      samples; 100 scenes, not 140, for the session's time), a cosine schedule of 2000 steps at
      2e-4: (command above) (1.12 h, median 2.02 s per step); `docs/model/stage10_candidate_*`;
      its last checkpoint is stage 11's start
  - stage: 11
    name: "11"
    shipped: true
    machine: "Xeon"
    from: "stage 10"
    data: [DATA, DATA2027, DATA2029]
    scenes: 368
    steps: 2800
    hours: "1.30"
    compare: "stage11_compare"
    train480: "stage11_train480_fp32"
    commands:
      - "maptr-train --config small --dataroot DATA --extra-train-root DATA2027 --extra-train-root DATA2029 --version v1.0-synth --out RUN11 --init-weights RUN10/last.pt --lr 2e-4 --backbone-lr-mult 1.0 --warmup-steps 100 --batch-size 4 --workers 1 --max-steps 2800 --seed 11 --bev-seg-weight 1 --pv-seg-weight 2 --depth-weight 3 --keep-every 1 --ckpt-every 100"
    notes: >-
      on the Xeon, from stage 10's last checkpoint (`RUN10/last.pt`, with its dense heads), the
      same heads, the training scenes of DATA, DATA2027 (regenerated there) and DATA2029 (368
      scenes, 14 720 samples, 3680 steps per epoch), a cosine schedule of 2800 steps at 2e-4 (what
      the session's time allowed): (command above) (1.30 h, median 1.60 s per step); its last
      checkpoint (`RUN11/last.pt`, step 2800), released, was shipped (`git show
      a239cb9:models/maptr_default.pt`)
  - stage: 12
    name: "12"
    shipped: true
    machine: "Xeon"
    from: "stage 11"
    data: [DATA, DATA2027, DATA2028, DATA2029]
    scenes: 508
    steps: 4400
    hours: "2.34"
    compare: "stage12_compare"
    train480: "stage12_train480_fp32"
    commands:
      - "maptr-train --config small --dataroot DATA --extra-train-root DATA2027 --extra-train-root DATA2028 --extra-train-root DATA2029 --version v1.0-synth --out RUN12 --init-weights RUN11/last.pt --lr 2e-4 --backbone-lr-mult 1.0 --warmup-steps 100 --batch-size 4 --workers 1 --max-steps 5080 --seed 12 --bev-seg-weight 1 --pv-seg-weight 2 --depth-weight 3 --keep-every 1 --ckpt-every 100"
      - "--resume --max-steps 4400 (the same command; after Ctrl-C at step 2081)"
    notes: >-
      on the Xeon, from stage 11's last checkpoint (`RUN11/last.pt`, with its dense heads), the
      same heads, the training scenes of DATA, DATA2027, DATA2028 (regenerated there) and DATA2029
      (508 scenes, 20 320 samples, 5080 steps per epoch), a cosine schedule at 2e-4 over two
      sessions: (command above), stopped (Ctrl-C) at step 2081 and continued with the same command
      and `--resume --max-steps 4400` for the session's time (the schedule is a function of the
      step and of `--max-steps`, so its learning rate stepped from 1.28e-4 down to 1.09e-4 there:
      `lr_factor` in `maptr_ros/training/optim.py` at step 2081 of 5080 and of 4400, times 2e-4;
      the trainer logs it as `lr` in `RUN12/metrics.jsonl` and then annealed to the end at step
      4400) (2.34 h on the trainer's clock, 2.17 with its stalls counted at the median: for about
      13 minutes it shared the cores with an evaluation; median 1.73 s per step); its last
      checkpoint (`RUN12/last.pt`, step 4400), released, was shipped (`git show
      077c386:models/maptr_default.pt`)
  - stage: 13
    name: "13"
    shipped: true
    machine: "Xeon"
    from: "stage 12"
    data: [DATA, DATA2027, DATA2028, DATA2029]
    scenes: 508
    steps: 3600
    hours: "1.75"
    compare: "stage13_compare"
    train480: "stage13_train480_fp32"
    commands:
      - "maptr-train --config small --dataroot DATA --extra-train-root DATA2027 --extra-train-root DATA2028 --extra-train-root DATA2029 --version v1.0-synth --out RUN13 --init-weights RUN12/last.pt --lr 2e-4 --backbone-lr-mult 1.0 --warmup-steps 100 --batch-size 4 --workers 1 --max-steps 3600 --seed 13 --bev-seg-weight 1 --pv-seg-weight 2 --depth-weight 3 --keep-every 1 --ckpt-every 100"
    notes: >-
      on the Xeon, from stage 12's last checkpoint (`RUN12/last.pt`, with its dense heads), the
      same heads and the same 508 training scenes (no new root: generating one takes 15 to 24
      minutes on the Xeon by tqdm, which this session's training needed), a cosine schedule of
      3600 steps at 2e-4 (what the session's time allowed): (command above) (1.75 h, median 1.60 s
      per step); its last checkpoint (`RUN13/last.pt`, step 3600), released, was shipped (`git
      show 4ecf1bf:models/maptr_default.pt`)
  - stage: 14
    name: "14 (not shipped)"
    shipped: false
    in_line: false
    machine: "Xeon"
    from: "stage 13"
    data: [DATA, DATA2027, DATA2028, DATA2029, DATA2030]
    scenes: 648
    steps: 3800
    hours: "1.60"
    compare: "stage14_candidate_compare"
    train480: "stage14_candidate_train480_fp32"
    commands:
      - "maptr-train --config small --dataroot DATA --extra-train-root DATA2027 --extra-train-root DATA2028 --extra-train-root DATA2029 --extra-train-root DATA2030 --version v1.0-synth --out RUN14 --init-weights RUN13/last.pt --lr 2e-4 --backbone-lr-mult 1.0 --warmup-steps 100 --batch-size 4 --workers 1 --max-steps 4800 --seed 14 --bev-seg-weight 1 --pv-seg-weight 2 --depth-weight 3 --keep-every 1 --ckpt-every 100"
      - "--resume --max-steps 4100 (the same command; after Ctrl-C at step 208)"
      - "--resume --max-steps 3800 (after stopping at step 1402)"
    notes: >-
      on the Xeon, from stage 13's last checkpoint (`RUN13/last.pt`, with its dense heads), the
      same heads, the training scenes of DATA, DATA2027, DATA2028, DATA2029 and DATA2030 (648
      scenes, 25 920 samples), a cosine schedule at 2e-4 over two sessions: (command above),
      stopped (Ctrl-C) at step 208, continued from there with `--resume --max-steps 4100`, stopped
      again at step 1402 (the machine's CPU steal had slowed the steps) and continued with
      `--resume --max-steps 3800` for the session's time (the learning rate stepped there from
      1.48e-4 to 1.40e-4, the trainer's `lr` at steps 1400 and 1410 of `RUN14/metrics.jsonl`)
      (1.60 h on the trainer's clock, median 1.36 s per step); `docs/model/stage14_candidate_*`;
      its last checkpoint (`RUN14/last.pt`, step 3800) was lost with that machine
  - stage: 15
    name: "15 (not shipped)"
    shipped: false
    in_line: true
    machine: "EPYC"
    from: "stage 13's file (dense heads fresh)"
    data: [DATA, DATA2031]
    scenes: 268
    steps: 2200
    hours: "1.19"
    compare: "stage15_candidate_compare"
    gain_over: "compare"
    train480: "stage15_candidate_train480_fp32"
    commands:
      - "maptr-train --config small --dataroot DATA --extra-train-root DATA2031 --version v1.0-synth --out RUN15 --init-weights models/maptr_default.pt --lr 2e-4 --backbone-lr-mult 1.0 --warmup-steps 100 --batch-size 4 --workers 1 --max-steps 3000 --seed 15 --bev-seg-weight 1 --pv-seg-weight 2 --depth-weight 3 --keep-every 1 --ckpt-every 100"
      - "--resume --max-steps 2680 (the same command; after Ctrl-C at step 43)"
      - "--resume --max-steps 2200 (after stopping at step 425)"
    notes: >-
      on another machine, a 2-core AMD EPYC (AVX2 only, fp32; the runs and data of stages 10 to 14
      had stayed on the Xeon), DATA regenerated there (17 min 16 s by tqdm) and one new root,
      `maptr-synth --out DATA2031 --scenes 140 --val-scenes 0 --seed 2031 --image-scale 0.2
      --workers 2` (17 min 45 s): DATA's and DATA2031's training scenes (268, 10 720 samples, 2680
      steps per epoch), from stage 13's file (`models/maptr_default.pt` then: its fp16 weights;
      the dense heads, which that release dropped, start fresh, as stage 10's did), a cosine
      schedule at 2e-4: (command above), stopped (Ctrl-C) at step 43 and continued with `--resume
      --max-steps 2680` (one epoch; in the warm-up, where the two schedules differ by less than
      0.1 %), stopped again at step 425 (its steps took about 2 s, not the 1.7 expected, so that
      it would end in the session's time) and continued with `--resume --max-steps 2200` (the
      learning rate stepped from 1.88e-4 to 1.82e-4 there: the trainer's `lr` at steps 420 and 430
      of `RUN15/metrics.jsonl`) (1.19 h on the trainer's clock, median 1.91 s per step);
      `docs/model/stage15_candidate_*`; released (`python -m maptr_ros.training.release
      RUN15/last.pt models/candidates/stage15.pt`, 8.4 MB, which keeps its trained dense heads
      under `training_weights`), it was in the tree as `models/candidates/stage15.pt`, stage 16's
      start, until stage 16's file replaced it (`git show f2e66fe:models/candidates/stage15.pt`)
  - stage: 16
    name: "16 (not shipped)"
    shipped: false
    in_line: true
    machine: "EPYC"
    from: "stage 15's file (dense heads carried)"
    data: [DATA, DATA2031]
    scenes: 268
    steps: 3200
    hours: "1.60"
    compare: "stage16_candidate_compare"
    train480: "stage16_candidate_train480_fp32"
    commands:
      - "maptr-train --config small --dataroot DATA --extra-train-root DATA2031 --version v1.0-synth --out RUN16 --init-weights models/candidates/stage15.pt --lr 2e-4 --backbone-lr-mult 1.0 --warmup-steps 100 --batch-size 4 --workers 1 --max-steps 3200 --seed 16 --bev-seg-weight 1 --pv-seg-weight 2 --depth-weight 3 --keep-every 1 --ckpt-every 100"
    notes: >-
      on the EPYC, from stage 15's file (`models/candidates/stage15.pt`, out of the tree since:
      `git show f2e66fe:models/candidates/stage15.pt > models/candidates/stage15.pt`; its fp16
      weights and, restored from `training_weights`, its trained dense heads), the same heads and
      the same 268 training scenes (DATA and DATA2031; no new root: one takes about 17 minutes to
      generate here, which this session's training needed), a cosine schedule of 3200 steps at
      2e-4: (command above), in one go (1.60 h on the trainer's clock, median 1.77 s per step);
      `docs/model/stage16_candidate_*`; released (`python -m maptr_ros.training.release
      RUN16/last.pt models/candidates/stage16.pt`, 8.4 MB, with its trained dense heads), it was
      in the tree as `models/candidates/stage16.pt`, stage 17's start, until stage 17 shipped
      (`git show 4ecf1bf:models/candidates/stage16.pt`)
  - stage: 17
    name: "17"
    shipped: true
    machine: "EPYC"
    from: "stage 16's file (dense heads carried)"
    data: [DATA, DATA2031, DATA2027]
    scenes: 408
    steps: 3500
    hours: "1.70"
    compare: "stage17_compare"
    train480: "stage17_train480_fp32"
    commands:
      - "maptr-train --config small --dataroot DATA --extra-train-root DATA2031 --extra-train-root DATA2027 --version v1.0-synth --out RUN17 --init-weights models/candidates/stage16.pt --lr 2e-4 --backbone-lr-mult 1.0 --warmup-steps 100 --batch-size 4 --workers 1 --max-steps 3500 --seed 17 --bev-seg-weight 1 --pv-seg-weight 2 --depth-weight 3 --keep-every 1 --ckpt-every 100"
    notes: >-
      on the EPYC, from stage 16's file (`models/candidates/stage16.pt` then: its fp16 weights and
      its trained dense heads), the same heads, the training scenes of DATA, DATA2031 and DATA2027
      (408 scenes, 16 320 samples, 4080 steps per epoch), a cosine schedule of 3500 steps at 2e-4
      (what the session's time allowed): (command above), in one go (1.70 h on the trainer's
      clock, median 1.72 s per step); its file was its last checkpoint (`RUN17/last.pt`, step
      3500), released with its dense heads; shipped until stage 18 (`git show
      85f8abd:models/maptr_default.pt`)
  - stage: 18
    name: "18 (this file)"
    shipped: true
    machine: "EPYC"
    from: "stage 17's file (dense heads carried)"
    data: [DATA, DATAF9110, DATAF9111, DATAF9112, DATAF9113, DATAF9114, DATAF9115, DATAF9116, DATAF9117, DATAF9118, DATAF9119, DATAF9120, DATAF9121]
    scenes: 224
    steps: 4422
    hours: "1.26"
    compare: "compare"
    commands:
      - "maptr-train --config small --dataroot DATA --extra-train-root DATAF9110 --extra-train-root DATAF9111 --extra-train-root DATAF9112 --extra-train-root DATAF9113 --extra-train-root DATAF9114 --extra-train-root DATAF9115 --extra-train-root DATAF9116 --extra-train-root DATAF9117 --extra-train-root DATAF9118 --extra-train-root DATAF9119 --extra-train-root DATAF9120 --extra-train-root DATAF9121 --version v1.0-synth --out RUN18 --init-weights models/maptr_default.pt --lr 2e-4 --backbone-lr-mult 1.0 --warmup-steps 100 --batch-size 4 --workers 1 --max-steps 5000 --seed 18 --bev-seg-weight 1 --pv-seg-weight 2 --depth-weight 3 --camera-robust --keep-every 1 --ckpt-every 100"
    notes: >-
      issue #45: the camera's own resolution. On the EPYC, from stage 17's file
      (`models/maptr_default.pt` then, with its trained dense heads), the training scenes of DATA
      (128, the 320 x 180 renders) and twelve 1600 x 900 roots of eight scenes each (seeds 9110
      to 9121, made as fresh evaluation seeds and turned into training data before any figure of
      them; 96 scenes), 224 scenes, 8960 samples, 2240 steps per epoch, with the camera-appearance
      augmentations (`--camera-robust`): (command above), stopped (SIGINT) at step 4422 of the
      5000-step cosine schedule (learning rate 7e-6 there, so that its measurement fitted the
      session) (1.26 h on the trainer's clock, median 1.02 s per step; validation after epoch 1:
      47.4). This file is `RUN18/last.pt` (step 4422) released with its dense heads. The ship
      rule from this stage on, decided when its 320 x 180 figures (validation and DATA777) were
      in and before any figure at 1600 x 900: the paired interval against the shipped model above
      zero on DATA777 rendered at 1600 x 900 (DATA777F, the same 15 scenes at the size a camera
      delivers), and at 320 x 180 no loss beyond 1 mAP (the issue's "within 1 mAP") on
      validation and DATA777; stage 18: +2.5 [+0.9, +3.8] at 1600 x 900, -0.5 on validation,
      -0.9 on DATA777
