# scripts/slurm/eval.sbatch submitted to a single-node Slurm on loopback that the test starts and stops (Debian's
# slurm-wlm and munge; any user): a 2-task array whose shards' summary must equal the unsharded run's. Skipped
# (exit 77, with the reason) where Slurm cannot start. About 10-30 s.
if(NOT TARGET spotter_eval OR NOT SPOTTER_BUILD_TOOLS)
  return()  # no spotter program to submit
endif()
add_test(NAME slurm_array_shards
         COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/slurm_array_test.sh $<TARGET_FILE:spotter_cli>)
# RUN_SERIAL: the two array tasks want the machine's CPUs, and ctest -j's other tests would slow them.
set_tests_properties(slurm_array_shards PROPERTIES LABELS slow SKIP_RETURN_CODE 77 TIMEOUT 300 RUN_SERIAL TRUE)
