# The project's HIL claws (issue 24), sourced by scripts/hil_claws.sh and
# scripts/finetune_levers.sh. Each is a `hil serve` whose plant is not the simulator's:
#
#   ideal         ROBEL's plant with the ideal drive (the simulator's own servo law)
#   nominal       ROBEL's plant, the realistic drive
#   weak          servo gain 1.2 N·m/rad (nominal 2), valve damping 0.2 (nominal 0.1)
#   stiff         valve friction 0.03 N·m (nominal 0) and damping 0.3 (3x nominal)
#   misassembled  every joint 0.05 rad off ROBEL's map (the runtime uses ROBEL's), and one
#                 10 Hz tick (100 ms) of latency before each goal position acts
#   scrambled     misassembled's drive, but each joint off by its own error, drawn once
#                 (Python's random.Random(24), uniform in ±0.05 rad): +21, +34, −32, +50, −31,
#                 +17, −41, +26, −35 mrad (joints 0–8): a claw the offset fit was not
#                 developed on
# Every claw but `ideal` uses `hil serve --drive realistic` (a 2 ms current loop, a dead band,
# gearbox friction), which no simulator here models.
#
# `claws_binaries` sets $B (the release binaries), `claws_workdir` makes $work (the scratch
# directory the claws live in).

# claws_binaries: $B, the release binaries the claw scripts run (hil, visa-runtime, visa-calib,
# visa-train), built into target/release unless $B already names a build (a copy keeps a long
# run apart from rebuilds, or compares builds on the same claws).
claws_binaries() {
    [[ -n ${B:-} ]] && return 0
    B=target/release
    cargo build --release -q -p hil -p visa-runtime -p calib-tools -p visa-train
}

# claws_workdir: makes $work, a scratch directory holding robel.toml (ROBEL's map, from
# `visa-calib default`), which goes, with every claw still served, when the script exits.
claws_workdir() {
    work=$(mktemp -d)
    trap 'stop_claws; rm -rf "$work"' EXIT
    "$B/visa-calib" default --out "$work/robel.toml" > /dev/null
}

claw_calib() { # claw [name] -> the path of its true calibration (and plant), $work/NAME.toml
    local f="$work/${2:-$1}.toml"
    case $1 in
        nominal | ideal) cp "$work/robel.toml" "$f" ;;
        weak) cp "$work/robel.toml" "$f"; printf '\n[plant]\nkp = 1.2\nvalve_damping = 0.2\n' >> "$f" ;;
        stiff) cp "$work/robel.toml" "$f"; printf '\n[plant]\nvalve_damping = 0.3\nvalve_friction = 0.03\n' >> "$f" ;;
        misassembled) python3 - "$work/robel.toml" "$f" <<'PY'
import re, sys
text = open(sys.argv[1]).read()
out = re.sub(r"^offset = (\S+)$", lambda m: f"offset = {float(m.group(1)) + 0.05}", text, flags=re.M)
open(sys.argv[2], "w").write(out)
PY
        ;;
        scrambled) python3 - "$work/robel.toml" "$f" <<'PY'
import re, sys
errors = iter([0.021, 0.034, -0.032, 0.05, -0.031, 0.017, -0.041, 0.026, -0.035])
text = open(sys.argv[1]).read()
out = re.sub(r"^offset = (\S+)$", lambda m: f"offset = {float(m.group(1)) + next(errors)}", text, flags=re.M)
assert next(errors, None) is None, "nine joints"
open(sys.argv[2], "w").write(out)
PY
        ;;
        *) echo "unknown claw $1" >&2; return 2 ;;
    esac
    echo "$f"
}

claw_drive() { # claw -> its `hil serve --drive`
    case $1 in
        ideal) echo ideal ;;
        misassembled | scrambled) echo "current_tau=2ms,deadband=0.01,friction=0.02,latency=100ms" ;;
        *) echo realistic ;;
    esac
}

# start_claw CLAW NAME: serves CLAW on the pty $work/NAME.pty in the background; sets $claw_pid
# and writes it to $work/NAME.pid, which stop_claw and stop_claws kill (a claw is never one of
# the script's jobs, so only the pid file reaches it).
start_claw() {
    local calib drive
    calib=$(claw_calib "$1" "$2") || return 2
    drive=$(claw_drive "$1")
    "$B/hil" serve --robot dclaw --calib "$calib" --drive "$drive" --link "$work/$2.pty" --pace \
        > "$work/$2.hil.log" 2>&1 &
    claw_pid=$!
    # Not one of the caller's jobs: a `wait -n` that waits for evaluations must not return
    # when a stopped claw's process ends (which ended a script before its last evaluation).
    disown "$claw_pid"
    echo "$claw_pid" > "$work/$2.pid"
    sleep 1
}

# stop_claw NAME: stops the claw served as NAME.
stop_claw() {
    [[ -f $work/$1.pid ]] || return 0
    kill "$(cat "$work/$1.pid")" 2>/dev/null || true
    rm -f "$work/$1.pid"
}

# stop_claws: stops every claw still served (for an EXIT trap).
stop_claws() {
    local f
    for f in "$work"/*.pid; do
        [[ -f $f ]] && kill "$(cat "$f")" 2>/dev/null
    done
    return 0
}

# run_on_claw NAME MODEL EPISODES SEED [visa-runtime flags...]: one visa-runtime session on the
# claw served as NAME; prints "successes episodes mean_final_error", or fails printing nothing.
# The runtime's whole summary line, with its ticks, overruns and worst start lateness (how
# well the loop kept its rate on a shared VM), is left in $work/NAME.summary for the caller
# to keep beside its figures.
run_on_claw() {
    local name=$1 model=$2 episodes=$3 seed=$4 line
    shift 4
    line=$("$B/visa-runtime" --port "$work/$name.pty" --model "$model" --episodes "$episodes" \
        --goal random --seed "$seed" --margin-ms 40 --max-failed-ticks 20 "$@" 2> "$work/$name.err" | tail -1) || {
        echo "$name: $model failed:" >&2; cat "$work/$name.err" >&2; return 1; }
    echo "$line" > "$work/$name.summary"
    echo "$line" | sed -E 's/.*success ([0-9]+)\/([0-9]+).*mean final angle error ([0-9.]+) rad.*/\1 \2 \3/'
}

# collect_logs CLAW MODEL EPISODES SEED EXPLORE DIR: EPISODES episodes of MODEL on CLAW with
# exploration EXPLORE and the goals of SEED, logged by visa-runtime (MCAP) into DIR; nothing
# when DIR exists. DIR appears only once the collection is complete.
collect_logs() {
    local claw=$1 model=$2 episodes=$3 seed=$4 explore=$5 dir=$6
    [[ -d $dir ]] && return 0
    rm -rf "$dir.tmp"
    start_claw "$claw" collect || return 1
    run_on_claw collect "$model" "$episodes" "$seed" --explore "$explore" --log "$dir.tmp" > /dev/null || {
        stop_claw collect; return 1; }
    stop_claw collect
    mv "$dir.tmp" "$dir"
}
