# Study settings for short studies (a handful of trials, as this 2-core machine affords):
# TPE models the results after 3 trials instead of 10, and the median pruner compares a trial
# with the others from the second finished trial on instead of the sixth.
# Used as CONFIG=benchmarks/reproduce-short.yaml benchmarks/reproduce.sh
sampler_options:
  n_startup_trials: 3
pruner_options:
  n_startup_trials: 1
