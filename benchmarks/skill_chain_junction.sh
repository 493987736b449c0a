#!/usr/bin/env bash
# skill_chain end to end with the compositional junction check (issue 17): generate 100 demonstrations ->
# lerobot-train (ready config, 4,000 steps) -> steer phi1/phi2 as the suite does (strict replay first; where it
# rejects every demonstration, compositional at the default junction threshold and at inf) -> eval.
# Usage: bash benchmarks/skill_chain_junction.sh GENERATION_SEED TRAINING_SEED [BATCH_SIZE]
#   (BATCH_SIZE: 128, the ready config's, by default; the small suite trains skill_chain at 256)
# Writes WORK_DIR/g<GEN>_t<SEED>/eval_<phi>_<replay>.json (WORK_DIR defaults to /tmp/skill_chain_junction);
# benchmarks/skill_chain_junction_table.py prints the table of every run found there.
set -u
GEN=$1; SEED=$2; BATCH=${3:-128}; W=${WORK_DIR:-/tmp/skill_chain_junction}; D=$W/g${GEN}_t${SEED}
[ "$BATCH" = 128 ] || D=${D}_b$BATCH
mkdir -p $D; cd "$(dirname "$0")/.."
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl OMP_NUM_THREADS=1
B=${VENV:-$PWD/.venv}/bin  # VENV: run a snapshot of the code (PYTHONPATH) with this checkout's venv
DATA=$W/data_g$GEN
if [ ! -f $DATA/meta/info.json ]; then
  nice -n 5 $B/lerobot-restruct generate --task skill_chain --episodes 100 --root $DATA --seed $GEN > $W/gen_g$GEN.log 2>&1 || exit 1
fi
CKPT=$D/train/checkpoints/last/pretrained_model
if [ ! -d $CKPT ]; then
  nice -n 5 $B/lerobot-train --config_path=configs/policy/skill_chain.json --dataset.root=$DATA --dataset.repo_id=local/sc_g$GEN \
    --steps=4000 --save_freq=4000 --output_dir=$D/train --seed=$SEED --batch_size=$BATCH > $D/train.log 2>&1 || exit 2
fi
for P in phi1 phi2; do
  if nice -n 5 $B/lerobot-restruct steer --policy.path=$CKPT --task=skill_chain --preference=$P --replay strict \
       --output_dir=$D/steer_${P}_strict --no_pictures > $D/steer_${P}_strict.log 2>&1; then
    RUNS="strict"
  else
    RUNS=""
    for TH in 1.5 inf; do
      nice -n 5 $B/lerobot-restruct steer --policy.path=$CKPT --task=skill_chain --preference=$P --replay compositional \
        --junction_threshold=$TH --output_dir=$D/steer_${P}_comp$TH --no_pictures > $D/steer_${P}_comp$TH.log 2>&1 \
        && RUNS="$RUNS comp$TH"
    done
  fi
  for R in $RUNS; do
    nice -n 5 $B/lerobot-restruct eval --policy.path=$D/steer_${P}_$R --task=skill_chain --preference=$P --episodes=10 \
      --seeds=0,1 --output=$D/eval_${P}_$R.json > $D/eval_${P}_$R.log 2>&1
  done
done
echo done > $D/DONE
