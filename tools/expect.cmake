# Runs COMMAND (a ;-list) and checks its exit code (EXIT) and that its output (stdout and stderr) matches REGEX:
#   cmake -DCOMMAND="a;b" -DEXIT=2 -DREGEX="..." -P expect.cmake
#   (-DTIMEOUT=seconds, 60 by default: a hung program fails instead of holding the suite)
if(NOT DEFINED TIMEOUT)
  set(TIMEOUT 60)
endif()
execute_process(COMMAND ${COMMAND} RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err TIMEOUT ${TIMEOUT})
set(all "${out}${err}")
if(NOT rc STREQUAL "${EXIT}")
  message(FATAL_ERROR "exit code ${rc}, expected ${EXIT}; output:\n${all}")
endif()
if(NOT all MATCHES "${REGEX}")
  message(FATAL_ERROR "the output does not match '${REGEX}':\n${all}")
endif()
