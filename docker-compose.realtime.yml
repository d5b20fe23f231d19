# Opt-in real time for the simulator and the flight software (project issues 11 and 14), on top of the
# main file (and the offline one, if used):
#
#   VFA_SIM_CLOCK=realtime docker-compose -f docker-compose.yml [-f docker-compose.offline.yml] \
#       -f docker-compose.realtime.yml up -d
#
# (VFA_SIM_CLOCK=realtime: the simulator paces by the wall clock instead of the default paced lockstep.)
#
# What the processes ask for (vfa-fsw run / vfa-sim serve, proto.realtime): SCHED_FIFO for the loop's
# thread and locked memory. They run as the unprivileged user vfa, and Docker gives a non-root process no
# effective capability (no ambient capabilities: with cap_add SYS_NICE its CapEff is 0), so the way in is
# the resource limits, which need no capability at all: RLIMIT_RTPRIO lets an unprivileged thread take
# SCHED_FIFO up to that priority, RLIMIT_MEMLOCK lets it lock its memory.
#
# The host must allow both, or the containers do not start ("error setting rlimit type 14"):
# - the Docker daemon's own hard limits must be at least these (systemd: LimitRTPRIO=99 and
#   LimitMEMLOCK=infinity in a drop-in for docker.service and containerd.service);
# - with cgroup v1 and real-time group scheduling, the container needs real-time CPU time: the daemon
#   started with --cpu-rt-runtime=950000 (it hands it down to the containers), and cpu_rt_runtime below.
# Without this file the processes fly on the default scheduler and report it (fallback_reasons).

services:
  simulator:
    ulimits:
      rtprio: 99
      memlock: -1
    cpu_rt_runtime: 400000
  flight-software:
    ulimits:
      rtprio: 99
      memlock: -1
    cpu_rt_runtime: 400000
