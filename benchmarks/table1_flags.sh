# Sourced by benchmarks/table1.sh: the evaluation flags of a task's studies, from the settings
# (environment) table1.sh documents. eval_flags TASK: every study of the task; search_eval_flags
# TASK: what a search's study adds, so that the default passes keep the settings they ran with
# (`study run` refuses a changed setting on a study that exists).

eval_every() {  # sparse evaluations where an episode is 1000 steps (30 of them per evaluation)
  case $1 in
    InvertedPendulum-v5|InvertedDoublePendulum-v5|Reacher-v5|Pusher-v5|Fetch*) echo 1000 ;;
    *) echo 2000 ;;
  esac
}

eval_flags() {  # --eval-every, and with EVAL_SCREEN=K screened evaluations where episodes are 1000 steps
  local every
  every=$(eval_every "$1")
  echo "--eval-every $every"
  if [ -n "${EVAL_SCREEN:-}" ] && [ "$every" = 2000 ]; then echo "--eval-screen $EVAL_SCREEN"; fi
  case $1 in InvertedPendulum-v5|InvertedDoublePendulum-v5) ;;
    *) if [ -n "${EVAL_FAR:-}" ]; then echo "--eval-far-every $((EVAL_FAR * every))"; fi ;;
  esac
  if [ -n "${EVAL_CONFIRM:-}" ]; then echo "--eval-confirm $EVAL_CONFIRM"; fi
}

search_eval_flags() {  # SEARCH_EVAL_SCREEN (where EVAL_SCREEN is off), EVAL_SCREEN_Z, SEARCH_EVAL_FAR
  local every screened=0
  every=$(eval_every "$1")
  [[ "$(eval_flags "$1")" == *--eval-screen* ]] && screened=1
  if [ -n "${SEARCH_EVAL_SCREEN:-}" ] && [ "$screened" = 0 ] && [ "$every" = 2000 ]; then
    echo "--eval-screen $SEARCH_EVAL_SCREEN"
    screened=1
  fi
  if [ -n "${EVAL_SCREEN_Z:-}" ] && [ "$screened" = 1 ]; then echo "--set eval.screen_z=$EVAL_SCREEN_Z"; fi
  case $1 in InvertedPendulum-v5|InvertedDoublePendulum-v5) ;;
    *) if [ -n "${SEARCH_EVAL_FAR:-}" ] && [ -z "${EVAL_FAR:-}" ]; then
         echo "--eval-far-every $((SEARCH_EVAL_FAR * every))"
       fi ;;
  esac
}
