# spotter: the command-line program (run, summary, plan check, arms). Without spotter::eval (no MuJoCo, libcurl or
# toml++), nothing is built here.
if(NOT TARGET spotter_eval)
  return()
endif()
find_package(CLI11 2 REQUIRED)
add_executable(spotter_cli spotter.cpp)
set_target_properties(spotter_cli PROPERTIES OUTPUT_NAME spotter)
target_link_libraries(spotter_cli PRIVATE spotter::eval CLI11::CLI11 spotter_warnings)
if(TARGET spotter_sanitizers)
  target_link_libraries(spotter_cli PRIVATE spotter_sanitizers)
endif()
if(SPOTTER_INSTALL)
  install(TARGETS spotter_cli)
endif()
if(SPOTTER_BUILD_TESTS)
  set(data ${PROJECT_SOURCE_DIR}/tests/data)
  # Bad input as a new user gives it: a clear message and the documented exit code, never an abort.
  function(spotter_cli_expect name exit regex)
    add_test(NAME ${name} COMMAND ${CMAKE_COMMAND} "-DCOMMAND=$<TARGET_FILE:spotter_cli>;${ARGN}"
             -DEXIT=${exit} "-DREGEX=${regex}" -P ${CMAKE_CURRENT_SOURCE_DIR}/expect.cmake)
  endfunction()
  spotter_cli_expect(plan_check_accepts 0 "OK intervene plan \\[\\{\"op\":\"retreat\",\"to\":\"pregrasp_anchor\"\\}"
                     plan check ${data}/reply_intervene.txt)
  spotter_cli_expect(plan_check_rejects 1 "REJECTED: step 2 \\(lift\\): \"height_m\" must be in \\(0, 0.3\\] m; got 0.5"
                     plan check --as plan ${data}/plan_invalid.json)
  spotter_cli_expect(plan_check_directory 2 "is a directory, not a file" plan check ${data})
  spotter_cli_expect(plan_check_endless_file 2 "/dev/zero is larger than 1048576 bytes" plan check /dev/zero)
  spotter_cli_expect(plan_check_missing_file 2 "cannot read /nonexistent/reply.txt: No such file" plan check /nonexistent/reply.txt)
  spotter_cli_expect(plan_check_control_characters 1 "unknown field \"\\\\u001b\\[31mred\"" plan check ${data}/reply_control_characters.txt)
  spotter_cli_expect(plan_check_bad_arms 2 "--robot-arms: 1 or 2" plan check --robot-arms 2x ${data}/reply_intervene.txt)
  spotter_cli_expect(cli_help 0 "spotter run --config" --help)
  spotter_cli_expect(cli_version 0 "spotter [0-9]+\\.[0-9]+\\.[0-9]+" --version)
  spotter_cli_expect(cli_no_subcommand 2 "A subcommand is required")
  spotter_cli_expect(cli_unknown_flag 2 "not expected: --bogus" run --config x --bogus)
  spotter_cli_expect(cli_run_needs_config 2 "--config is required" run)
  spotter_cli_expect(cli_arms 0 "oracle-retry +PRIVILEGED" arms)
  # spotter run: every bad flag, path or config is exit 2 with a message, before any episode runs.
  set(config ${PROJECT_SOURCE_DIR}/configs/tabletop.toml)
  set(tiny --config ${config} --set ${data}/set_tiny.txt --no-traces)
  spotter_cli_expect(cli_bad_config 2 "config_bad.toml:3: run.lanes must be in 1..256 \\(got 0\\).*config_bad.toml:6: supervisor.api must be .chat. or .responses."
                     run --config ${data}/config_bad.toml)
  spotter_cli_expect(cli_missing_config 2 "cannot read /nonexistent.toml" run --config /nonexistent.toml)
  spotter_cli_expect(cli_lanes_strict 2 "--lanes .2x.: expected a whole number in 1..256" run ${tiny} --lanes 2x)
  spotter_cli_expect(cli_lanes_octal 2 "--lanes . 2." run ${tiny} "--lanes= 2")
  spotter_cli_expect(cli_unknown_arm 2 "--arms: unknown arm .spoter." run ${tiny} --arms alone,spoter)
  spotter_cli_expect(cli_shard_range 2 "--shard .2/2.: expected i/n with 0 <= i < n" run ${tiny} --shard 2/2)
  spotter_cli_expect(cli_empty_config 0 "/dev/null sets nothing but defaults: set builtin:tabletop-full, arms alone-1.0x,alone,spotter, out out/eval"
                     run --config /dev/null --print-config)
  # An empty value as a shell gives it (`--out "$UNSET"`): CMake drops empty list items, so sh passes it.
  foreach(flag out lanes shard set)
    add_test(NAME cli_empty_${flag} COMMAND ${CMAKE_COMMAND}
             "-DCOMMAND=/bin/sh;-c;exec \"$0\" run --config ${config} --${flag} '';$<TARGET_FILE:spotter_cli>"
             -DEXIT=2 "-DREGEX=--${flag} \"\": an empty value; leave the option out" -P ${CMAKE_CURRENT_SOURCE_DIR}/expect.cmake)
  endforeach()
  spotter_cli_expect(cli_shard_empty 2 "shard 2/3 of .* is empty" run ${tiny} --shard 2/3)
  spotter_cli_expect(cli_unknown_set 2 "unknown built-in set .builtin:nope." run --config ${config} --set builtin:nope)
  spotter_cli_expect(cli_bad_set_line 2 "config_bad.toml:2: expected TASK:SEED:EPISODE" run --config ${config} --set ${data}/config_bad.toml)
  spotter_cli_expect(cli_only_unknown 2 "--only .PickLemon.: the set has no episode of task .PickLemon." run ${tiny} --only PickLemon)
  spotter_cli_expect(cli_only_seed 2 "seed 7 is not the set's for this task \\(its seeds: 500\\)" run ${tiny} --only OpenDrawer:7:0)
  spotter_cli_expect(cli_out_proc 2 "cannot create /proc/x" run ${tiny} --out /proc/x/eval)
  spotter_cli_expect(cli_out_file 2 "cannot create .*tabletop.toml: Not a directory" run ${tiny} --out ${config})
  spotter_cli_expect(cli_print_config 0 "lanes = 7" run --config ${config} --lanes 7 --print-config)
  # The policy-server templates read as they are shipped; an absent server is named before any episode.
  spotter_cli_expect(cli_config_policy_npz 0 "kind = .http-npz..*url = .http://127.0.0.1:8777..*compress = true"
                     run --config ${PROJECT_SOURCE_DIR}/configs/policy-npz.toml --print-config)
  spotter_cli_expect(cli_config_policy_openpi 0 "url = .ws://127.0.0.1:8000..*layout = .libero..*execute_steps = 5"
                     run --config ${PROJECT_SOURCE_DIR}/configs/policy-openpi.toml --print-config)
  spotter_cli_expect(cli_config_remote 0 "kind = .remote..*url = .http://127.0.0.1:8100..*oracle_url = .http://127.0.0.1:8101."
                     run --config ${PROJECT_SOURCE_DIR}/configs/remote.toml --print-config)
  spotter_cli_expect(cli_world_absent 2 "the simulator service does not answer:.*http://127.0.0.1:1"
                     run --config ${data}/config_world_absent.toml --set ${data}/set_tiny.txt --no-traces)
  spotter_cli_expect(cli_world_no_url 2 "world.kind = \"remote\" needs world.url = \"http://host:port\""
                     run --config ${data}/config_world_no_url.toml --print-config)
  # An empty review folder publishes nothing, and says so.
  add_test(NAME cli_lessons_publish_empty COMMAND ${CMAKE_COMMAND}
           "-DCOMMAND=/bin/sh;-c;d=$(mktemp -d) && trap 'rm -rf \"$d\"' EXIT && \"$0\" lessons publish \"$d\" --library \"$d/lib\";$<TARGET_FILE:spotter_cli>"
           -DEXIT=0 "-DREGEX=nothing to publish: .* holds no lessons" -P ${CMAKE_CURRENT_SOURCE_DIR}/expect.cmake)
  spotter_cli_expect(cli_serve_world_image_px 2 "--image-px: 64 not in \\{128,256\\}" serve-world --image-px 64)
  add_test(NAME cli_serve_world COMMAND ${CMAKE_COMMAND}
           "-DCOMMAND=${CMAKE_CURRENT_SOURCE_DIR}/serve_world_test.sh;$<TARGET_FILE:spotter_cli>" -DEXIT=0
           "-DREGEX=info ok: 6 tasks.*stopping \\([0-9]+ requests served, 0 sessions open\\)"
           -P ${CMAKE_CURRENT_SOURCE_DIR}/expect.cmake)
  # spotter experiment: language feedback needs a policy that reads its instruction; scorers are named.
  set(tiny_set --config ${config} --set ${data}/set_tiny.txt)
  spotter_cli_expect(cli_experiment_feedback_scripted 2 "--feedback language needs a policy that takes free text"
                     experiment correction ${tiny_set} --feedback language)
  spotter_cli_expect(cli_experiment_feedback_unknown 2 "--feedback: spoken not in \\{resample,language\\}"
                     experiment correction ${tiny_set} --feedback spoken)
  spotter_cli_expect(cli_experiment_scorer_unknown 2 "--scorers: oracle not in"
                     experiment ranking ${tiny_set} --scorers random,oracle)
  spotter_cli_expect(cli_experiment_vlm_scorer_no_server 2 "the VLM grasp scorer needs supervisor.urls"
                     experiment ranking ${tiny_set} --scorers random,vlm)
  spotter_cli_expect(cli_policy_absent 2 "the policy server does not answer:.*http://127.0.0.1:1"
                     run --config ${data}/config_policy_absent.toml --set ${data}/set_tiny.txt --no-traces)
  add_test(NAME cli_slurm_out_of_range COMMAND ${CMAKE_COMMAND} -E env SLURM_ARRAY_TASK_ID=3 SLURM_ARRAY_TASK_COUNT=2
           ${CMAKE_COMMAND} "-DCOMMAND=$<TARGET_FILE:spotter_cli>;run;${tiny}" -DEXIT=2
           "-DREGEX=SLURM_ARRAY_TASK_ID=3 of SLURM_ARRAY_TASK_COUNT=2 is not a shard" -P ${CMAKE_CURRENT_SOURCE_DIR}/expect.cmake)
  # A rerun of one shard (`sbatch --array=7`) is an array of one: refused, not run as the whole set.
  add_test(NAME cli_slurm_rerun_needs_shard COMMAND ${CMAKE_COMMAND} -E env SLURM_ARRAY_TASK_ID=7
           SLURM_ARRAY_TASK_MIN=7 SLURM_ARRAY_TASK_COUNT=1
           ${CMAKE_COMMAND} "-DCOMMAND=$<TARGET_FILE:spotter_cli>;run;${tiny}" -DEXIT=2
           "-DREGEX=SLURM_ARRAY_TASK_ID=7 is in an array that starts at 7.*pass --shard 7/N"
           -P ${CMAKE_CURRENT_SOURCE_DIR}/expect.cmake)
  # An array with a gap (`--array=0,5`): its count is not the run's shard count.
  add_test(NAME cli_slurm_array_with_gap COMMAND ${CMAKE_COMMAND} -E env SLURM_ARRAY_TASK_ID=5
           SLURM_ARRAY_TASK_MIN=0 SLURM_ARRAY_TASK_MAX=5 SLURM_ARRAY_TASK_COUNT=2
           ${CMAKE_COMMAND} "-DCOMMAND=$<TARGET_FILE:spotter_cli>;run;${tiny}" -DEXIT=2
           "-DREGEX=the array 0..5 has 2 tasks, not 6" -P ${CMAKE_CURRENT_SOURCE_DIR}/expect.cmake)
  add_test(NAME cli_indexed_job_needs_count COMMAND ${CMAKE_COMMAND} -E env JOB_COMPLETION_INDEX=0
           ${CMAKE_COMMAND} "-DCOMMAND=$<TARGET_FILE:spotter_cli>;run;${tiny}" -DEXIT=2
           "-DREGEX=set SPOTTER_SHARD_COUNT" -P ${CMAKE_CURRENT_SOURCE_DIR}/expect.cmake)
  # A real run, then a run of another config into its directory (refused), then its summary.
  set(out ${CMAKE_CURRENT_BINARY_DIR}/cli_run)
  add_test(NAME cli_run_clean COMMAND ${CMAKE_COMMAND} -E rm -rf ${out})
  spotter_cli_expect(cli_run 0 "results: .*cli_run/results.jsonl \\(4 ran now, 0 already there, 4 of 4 done\\)"
                     run ${tiny} --arms alone,spotter --out ${out})
  spotter_cli_expect(cli_run_resumes 0 "\\(0 ran now, 4 already there, 4 of 4 done\\)" run ${tiny} --arms alone,spotter --out ${out})
  spotter_cli_expect(cli_run_other_config 2 "cli_run holds results of another config" run --config ${data}/config_other.toml
                     --set ${data}/set_tiny.txt --out ${out})
  spotter_cli_expect(cli_summary_directory 0 "spotter +100.0" summary ${out})
  set_tests_properties(cli_run_clean PROPERTIES FIXTURES_SETUP cli_clean)
  set_tests_properties(cli_run PROPERTIES FIXTURES_REQUIRED cli_clean FIXTURES_SETUP cli_results)
  set_tests_properties(cli_run_resumes cli_run_other_config cli_summary_directory PROPERTIES FIXTURES_REQUIRED cli_results
                       RESOURCE_LOCK cli_run)
  spotter_cli_expect(cli_summary_file 0 "alone +0.0 +100.0 +50.0" summary ${data}/results_tiny.jsonl)
  spotter_cli_expect(cli_summary_other_config 2 "results of config 0123456789abcdef.*they do not merge"
                     summary ${data}/results_tiny.jsonl ${data}/results_other_config.jsonl)
  spotter_cli_expect(cli_summary_duplicates 2 "is also at" summary ${data}/results_tiny.jsonl ${data}/results_tiny.jsonl)
  spotter_cli_expect(cli_summary_missing 2 "/nonexistent: no such file or directory" summary /nonexistent)
endif()

if(SPOTTER_BUILD_TESTS)
  spotter_label_directory_tests(integration)
endif()
