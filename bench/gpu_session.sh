#!/usr/bin/env bash
# All GPU work of an accuracy session on the lent NVIDIA machine, in stages that each fit one 10-minute command:
#   bash bench/gpu_session.sh variants        tracker settings compared (PF-PSO 300x10, every everyday motion)
#   bash bench/gpu_session.sh gpu             4 algorithms, defaults, attribution, PF-PSO budget sweep (one command)
#   bash bench/gpu_session.sh full [SETS...]  4 algorithms at equal budget + attribution + budget sweep
#   bash bench/gpu_session.sh checks          kernel tests on the GPU and on PoCL 5.0, fused launches, batch B sweep,
#                                             Table 1 with both (issues 11, 15)
#   bash bench/gpu_session.sh batch           the batched tracker's tests on the GPU and its B sweep (~3 min)
#   bash bench/gpu_session.sh refine          the limb refinement on the device (refine.cl): its tests on the GPU,
#                                             PF-PSO with it off / on the device / on the host (bench/fused.py),
#                                             a fitness profile, PF-PSO's budget sweep with it (~9 min)
#   bash bench/gpu_session.sh s12             the refinement's tests and frame time, the frame loop end to end,
#                                             the PoCL 5.0 probe, the B sweep: one call (~9 min)
#   bash bench/gpu_session.sh pocl5           which kernel tests abort on the machine's PoCL 5.0, file by file (-v -x:
#                                             the last test named is the one that aborted; ~2 min)
# Needs the pyopencl wheels in .gpuwheels/ (copied from ../shared/gpu/wheels; carried with the call) and writes
# what comes back under $OUT (a tarball of bench/results/accuracy-*, the log, nvidia-smi's card and driver).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
OUT="${OUT:-/tmp/gpu-out}"; mkdir -p "$OUT"
stage="${1:-variants}"; shift || true
# refuse an unknown stage before any set-up: a lent machine's time is scarce (a session once named its own number)
case "$stage" in
variants|gpu|full|checks|batch|refine|s12|pocl5) ;;
*) echo "unknown stage '$stage': one of variants gpu full checks batch refine s12 pocl5" >&2; exit 2 ;;
esac
python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .gpuwheels/*.whl >/dev/null 2>&1 || true
export PYTHONPATH="/tmp/site:$PWD${PYTHONPATH:+:$PYTHONPATH}" OCL_ICD_FILENAMES=/usr/lib/libnvidia-opencl.so.1
unset OCL_ICD_VENDORS
export PYTHONUNBUFFERED=1 CLPFPSO_DEVICE=nvidia
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv | tee "$OUT/gpu.txt"
log="$OUT/$stage.log"
# each kernel test file in its own process on the machine's PoCL (an abort ends only that file; -v -x: the last
# test named is the one that aborted), FILE_TIMEOUT seconds each
pocl_test_files() {
    for f in "$@"; do
        echo "=== pocl $f" | tee -a "$log"
        ( CLPFPSO_DEVICE=pocl timeout "$FILE_TIMEOUT" python3 -m pytest -v -x -p no:cacheprovider "$f" 2>&1 \
            | grep -E "PASSED|FAILED|ERROR|SKIPPED|Assert|assert|abort|Error|passed|failed" | tail -4; \
          echo "rc=${PIPESTATUS[0]}" ) | tee -a "$log" || true
    done
}
jobs=$(( $(nproc) - 2 ))
case "$stage" in
variants)
    # kernels on this device first (a failure here is worth more than any figure below)
    python3 -m pytest -q -p no:cacheprovider tests/test_tracker_kernels.py tests/test_tracker_model.py 2>&1 | tail -3 | tee "$log" || true
    # the four algorithms at equal budget, and PF-PSO with each of this round's settings switched off or on;
    # stopped at 540 s so that what it saved comes back (it saves after every motion and algorithm)
    V="pf,pso,apf,pfpso,pfpso~paper,pfpso~vel,pfpso~cw,pfpso~hier,pfpso~swap,pfpso~joints,pfpso~w2half"
    timeout 540 python3 bench/accuracy.py --device nvidia --jobs "$jobs" --attribute pfpso --tag variants --algorithms "$V" \
        --set pfpso~paper.lost_delta=0 --set pfpso~paper.recover_mm=0 \
        --set pfpso~vel.motion_gain=0.5 --set pfpso~vel.motion_adapt=1 \
        --set pfpso~cw.camera_weighting=true \
        --set 'pfpso~hier.partition="hierarchical"' \
        --set pfpso~swap.swap_legs=0.05 --set pfpso~swap.swap_arms=0.05 \
        --set 'pfpso~joints.shape="joints"' --set pfpso~w2half.w2=0.5 "$@" 2>&1 | tee -a "$log" || true
    ;;
gpu)
    # the four algorithms at the paper's budget with the committed defaults, attribution, and PF-PSO's budget
    # sweep by device time; stopped at 480 s so that what it saved comes back
    timeout "${BENCH_TIMEOUT:-480}" python3 bench/accuracy.py --device nvidia --jobs "$jobs" --attribute pfpso --tag gpu --sweep \
        --sweep-algorithms pfpso --sweep-budgets 300x10,500x20,1000x30,2500x40 "$@" 2>&1 | tee -a "$log" || true
    ;;
full)
    timeout 540 python3 bench/accuracy.py --device nvidia --jobs "$jobs" --acrobatics --sweep --resume "$@" 2>&1 \
        | tee -a "$log" || true
    ;;
checks)
    # issue 11: the kernel tests on the GPU and on the machine's 16-core PoCL 5.0 (LLVM 16), each in its own
    # process (an abort there must not take the rest with it), then Table 1 with both devices in one run
    T="tests/test_fused.py tests/test_launch_counts.py tests/test_tracker_kernels.py tests/test_primitives.py tests/test_layout.py tests/test_fitness.py"
    for d in nvidia pocl; do
        echo "=== tests on $d" | tee -a "$log"
        ( CLPFPSO_DEVICE=$d timeout "${TEST_TIMEOUT:-150}" python3 -m pytest -q -x -p no:cacheprovider -rf $T 2>&1 | tail -25; \
          echo "rc=${PIPESTATUS[0]}" ) | tee -a "$log" "$OUT/tests-$d.log" || true
    done
    devs="--device nvidia"
    # Table 1 takes PoCL when its tests passed, or ran out of time without aborting
    if grep -qE "rc=(0|124)$" "$OUT/tests-pocl.log"; then devs="$devs --device pocl"; fi
    # fused vs un-fused launches on the GPU (issue 11 item 4: the GPU frame is bound by launches), then Table 1
    for a in "pfpso --particles 300 --iterations 10" "pf --particles 4000 --iterations 1"; do
        timeout "${FUSED_TIMEOUT:-40}" python3 bench/fused.py --device nvidia --algorithm $a --frames 20 --rounds 5 2>&1 | tail -4 | tee -a "$log" || true
    done
    # issue 15 item 4: sequence-frames/s of one BatchTracker against B (target: B = 32 >= 20x B = 1)
    timeout "${BATCH_TIMEOUT:-120}" python3 bench/batch_gpu.py --device nvidia --B 1,4,16,32,64 --frames 4 2>&1 \
        | tail -12 | tee -a "$log" || true
    # issue 15: clpfpso batch with one worker (the GPU) and two (the GPU and the 16-core PoCL, round robin over
    # the working devices), one trial per task against 16 in the same launches
    timeout "${TRIALS_TIMEOUT:-120}" python3 bench/batch.py --device nvidia,pocl --workers 1,2 --batches 1,16 --trials 16 \
        --frames 20 2>&1 | tail -6 | tee -a "$log" || true
    timeout "${BENCH_TIMEOUT:-200}" python3 bench/table1.py $devs --frames 12 --tag gpu-vs-pocl 2>&1 | tail -30 | tee -a "$log" || true
    tar czf "$OUT/results-$stage.tgz" bench/results/table1-* bench/results/batchgpu-* bench/results/batch-* 2>/dev/null || true
    exit 0
    ;;
batch)
    # the shortest useful call (issue 15's target): the batched tracker's kernel tests on the GPU, then
    # sequence-frames/s of one BatchTracker against B
    timeout "${TEST_TIMEOUT:-60}" python3 -m pytest -q -x -p no:cacheprovider tests/test_batch_tracker.py 2>&1 \
        | tail -3 | tee -a "$log" || true
    timeout "${BATCH_TIMEOUT:-120}" python3 bench/batch_gpu.py --device nvidia --B 1,4,16,32,64 --frames 4 2>&1 \
        | tail -12 | tee -a "$log" || true
    tar czf "$OUT/results-$stage.tgz" bench/results/batchgpu-* 2>/dev/null || true
    exit 0
    ;;
refine)
    # issue 11 / 10: the limb refinement's kernels on this device, then the frame's time with it off, on the device
    # and on the host (one process, alternating), then the budget sweep with it (no loose clothes, 1 seed: the
    # sweep of 2026-12-17 without it is accuracy-s10gpu-nc-norefine-*)
    T="tests/test_refine.py tests/test_launch_counts.py tests/test_fused.py tests/test_layout.py tests/test_batch_tracker.py"
    ( timeout "${TEST_TIMEOUT:-120}" python3 -m pytest -q -p no:cacheprovider -rf $T \
        "tests/test_trackers.py::test_limb_refine_on_the_device_adopts_what_the_host_driver_adopts" 2>&1 | tail -25; \
      echo "rc=${PIPESTATUS[0]}" ) | tee -a "$log" "$OUT/tests-nvidia.log" || true
    timeout "${BENCH_TIMEOUT:-120}" python3 bench/fused.py --device nvidia --paths norefine,refine,refine-host \
        --frames 12 --rounds 5 --json "fused-refine-${TAG:-s11}-nvidia" 2>&1 | tail -4 | tee -a "$log" || true
    # issue 11 item 6: where the fitness time goes (work-group size, spans, projection per camera; stages)
    for o in "" "--wg 32" "--wg 128" "--project-per-camera 0"; do
        echo "=== fitness $o" | tee -a "$log"
        timeout "${FIT_TIMEOUT:-30}" python3 bench/fitness.py --device nvidia $o --out "$OUT/fitness${o// /}" 2>&1 | tail -3 \
            | tee -a "$log" || true
    done
    # sequence-frames/s of one BatchTracker against B, with the (batched) limb refinement of the defaults
    timeout "${BATCH_TIMEOUT:-60}" python3 bench/batch_gpu.py --device nvidia --B 1,16,64 --frames 4 2>&1 \
        | tail -6 | tee -a "$log" || true
    timeout "${SWEEP_TIMEOUT:-300}" python3 bench/accuracy.py --device nvidia --jobs "$jobs" --seeds 1 --vary-subject \
        --synth clothing='"none"' --algorithms pfpso --attribute none --no-check --tag "${TAG:-s11}gpu-nc-devlimb" \
        --sweep --sweep-algorithms pfpso --sweep-budgets "${BUDGETS:-300x10,500x20,1000x30,2500x40}" "$@" 2>&1 | tail -30 \
        | tee -a "$log" || true
    tar czf "$OUT/results-$stage.tgz" bench/results/fused-refine-* bench/results/batchgpu-* bench/results/accuracy-"${TAG:-s11}"gpu-* 2>/dev/null || true
    exit 0
    ;;
s12)
    # one call for the twelfth session's open GPU questions, most important first (~9 min): the limb
    # refinement's kernels and the exposed outline on this device; the PF-PSO frame with the refinement off / on
    # the device / on the host (issue 11's 0.5 ms); the frame loop end to end (issue 14's 30 frames/s); which
    # shapes PoCL 5.0 aborts on, and whether the raster rewrite passes there; the batched B sweep
    T="tests/test_refine.py tests/test_launch_counts.py tests/test_fused.py tests/test_batch_tracker.py"
    ( timeout "${TEST_TIMEOUT:-80}" python3 -m pytest -q -p no:cacheprovider -rf $T \
        "tests/test_trackers.py::test_limb_refine_on_the_device_adopts_what_the_host_driver_adopts" \
        "tests/test_fitness.py::test_exposed_outline_full_pipeline_matches_the_oracle" \
        tests/test_appearance.py tests/test_observe_device.py tests/test_propose.py "tests/test_fitness.py::test_colour_term_matches_the_oracle_on_the_kernels_ranks" \
        "tests/test_fitness.py::test_colour_term_full_pipeline_matches_the_oracle" "tests/test_fitness.py::test_colour_planes_kernel_matches_the_twin" 2>&1 | tail -12; \
      echo "rc=${PIPESTATUS[0]}" ) | tee -a "$log" "$OUT/tests-nvidia.log" || true
    timeout "${BENCH_TIMEOUT:-70}" python3 bench/fused.py --device nvidia --paths norefine,refine,refine-host \
        --frames 12 --rounds 5 --json "fused-refine-s12-nvidia" 2>&1 | grep -v warning | tail -4 | tee -a "$log" || true
    timeout "${PIPE_TIMEOUT:-90}" python3 bench/pipeline.py --device nvidia --frames 20 --cameras 4 \
        --observe-on-device --tag -s12 2>&1 | grep -v warning | tail -14 | tee -a "$log" || true
    timeout "${PROBE_TIMEOUT:-80}" python3 bench/pocl_probe.py --device pocl --timeout 25 --only shape,fitness-wg16 \
        --out "$OUT/pocl-probe.json" 2>&1 | tee -a "$log" || true
    timeout "${PROBE_TIMEOUT:-80}" python3 bench/pocl_probe.py --device pocl --timeout 25 --only fitness-wg16 \
        --rewrite constant-trip --out "$OUT/pocl-probe-rewrite.json" 2>&1 | tee -a "$log" || true
    FILE_TIMEOUT="${FILE_TIMEOUT:-15}" pocl_test_files tests/test_fitness.py tests/test_refine.py \
        tests/test_tracker_kernels.py tests/test_fused.py
    timeout "${BATCH_TIMEOUT:-50}" python3 bench/batch_gpu.py --device nvidia --B 1,16,64 --frames 4 2>&1 \
        | grep -v warning | tail -6 | tee -a "$log" || true
    tar czf "$OUT/results-$stage.tgz" bench/results/fused-refine-s12-* bench/results/pipeline-* bench/results/batchgpu-* \
        2>/dev/null || true
    exit 0
    ;;
pocl5)
    # issue 11 item 5: which control-flow shapes and which fitness variants abort there (bench/pocl_probe.py,
    # each case in its own process; PROBE_SOURCES="--rewrite constant-trip" or "--source raster.cl=PATH" compares
    # a rewrite in the same run)
    timeout "${PROBE_TIMEOUT:-150}" python3 bench/pocl_probe.py --device pocl --timeout 30 --out "$OUT/pocl-probe.json" \
        2>&1 | tee -a "$log" || true
    if [ -n "${PROBE_SOURCES:-}" ]; then
        timeout "${PROBE_TIMEOUT:-150}" python3 bench/pocl_probe.py --device pocl --timeout 30 --only fitness \
            $PROBE_SOURCES --out "$OUT/pocl-probe-rewrite.json" 2>&1 | tee -a "$log" || true
    fi
    FILE_TIMEOUT="${FILE_TIMEOUT:-25}" pocl_test_files tests/test_primitives.py tests/test_kinematics.py \
        tests/test_fitness.py tests/test_refine.py tests/test_tracker_kernels.py tests/test_fused.py
    exit 0
    ;;
*) echo "unknown stage $stage" >&2; exit 2 ;;
esac
tar czf "$OUT/results-$stage.tgz" bench/results/accuracy-*
