# Sourced by the data scripts (general_model_data.sh, cross_generator_data.sh): `add NAME OPTIONS...`
# queues `premamba simulate OPTIONS` into $D/NAME, `run_jobs` runs the queue $JOBS at a time. A
# set that exists is kept; each is written to NAME.tmp and renamed when complete; ONLY="NAME ..."
# runs just those. Needs S (the binary), D (the data folder) and JOBS.
jobs_list=()
add() { jobs_list+=("$*"); }
run_one() {
  local name=$1
  shift
  [ -n "${ONLY:-}" ] && [[ " $ONLY " != *" $name "* ]] && return 0
  { [ -d "$D/$name/sythetic" ] || [ -d "$D/$name/composite_10mm" ]; } && return 0
  echo "simulate $name $*"
  $S --threads 1 simulate -q -o "$D/$name.tmp" "$@" > "$D/$name.log" 2>&1
  rm -rf "$D/$name"
  mv "$D/$name.tmp" "$D/$name"
}
run_jobs() {
  local running=0 job
  for job in "${jobs_list[@]}"; do
    # shellcheck disable=SC2086
    run_one $job &
    running=$((running + 1))
    if [ "$running" -ge "$JOBS" ]; then
      wait -n
      running=$((running - 1))
    fi
  done
  wait
}
