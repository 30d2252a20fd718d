# Alert rules of the rtmd daemon (promtool check rules; unit tests in rtmd-alerts.test.yml).
# Metric names: rtmd/daemon/metrics.py. Thresholds and their reasons:
#   "No successful cycle" = 2 Ts in wall seconds, from the daemon's own gauges
#   (rtmd_control_period_seconds / rtmd_time_scale), so a config with another Ts or a
#   bench at a time scale needs no edit here.
#   Reference band = 3 C: RTM tolerates 2 to 3 C of deviation (shared/spec/scenarios.md);
#   it must hold 10 min, so a ramp's transient lag does not page anyone.
#   Bus errors: the driver retries single timeouts; 3 errors in 10 min is a degrading link.
#   Severity: "critical" only when the heaters are off (a trip, rtmd_trip_active) or the daemon is
#   gone, or the heaters are not read back off after a trip; an alarm or a warning of the safety
#   layer (control goes on: rtmd_alarm_active{severity="alarm"|"warning"}) is "warning", and keeps
#   its own severity in the alarm_severity label (alertmanager.yml routes on severity).
#   rtmd_schedule_missed_deadlines_total{job} is scraped as exported_job (job is the target's label).
groups:
  - name: rtmd
    rules:
      - alert: RtmdDown
        expr: up{job="rtmd"} == 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "rtmd exporter {{ $labels.instance }} is down"
          description: "Prometheus has not scraped the rtmd daemon for 1 min: the daemon or its host is down (the station's watchdog switches the heaters off)."

      - alert: RtmdNoSuccessfulCycle
        expr: |
          (time() - rtmd_last_successful_cycle_timestamp_seconds)
            > on(instance, job) (2 * rtmd_control_period_seconds / rtmd_time_scale)
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "rtmd {{ $labels.instance }}: no successful control cycle for 2 Ts"
          description: "The last successful control cycle is {{ $value | humanizeDuration }} old."

      - alert: RtmdTripLatched
        expr: rtmd_trip_active > 0
        for: 0m
        labels:
          severity: critical
        annotations:
          summary: "rtmd {{ $labels.instance }}: trip {{ $labels.code }} latched, heaters off"
          description: "The daemon switched every heater off and holds them off (rtmd_outputs_off_confirmed says whether the station read them back off); clear the cause, then 'rtmd ctl reset'."

      - alert: RtmdOutputsNotConfirmedOff
        expr: |
          rtmd_outputs_off_confirmed == 0
          and on(instance, job) max by (instance, job) (rtmd_trip_active) > 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "rtmd {{ $labels.instance }}: a trip is latched but the station does not read the heaters back off"
          description: "The enable coil, a duty register or a heater current still reads on 1 min after the trip; the daemon stopped kicking the station's watchdog so the station drops its outputs. Check the station and the contactor on site."

      - alert: RtmdAlarmActive
        expr: rtmd_alarm_active{severity=~"alarm|warning"} > 0
        for: 1m
        labels:
          severity: warning
          alarm_severity: "{{ $labels.severity }}"
        annotations:
          summary: "rtmd {{ $labels.instance }}: {{ $labels.severity }} {{ $labels.code }} active"
          description: "Control goes on (a failed sensor or heater is left out, a deviation is reported); 'rtmd ctl status' names the channel or heater."

      - alert: RtmdWaitingForStation
        expr: rtmd_waiting_for_station == 1
        for: 2m
        labels:
          severity: warning
        annotations:
          summary: "rtmd {{ $labels.instance }}: waiting for the I/O station"
          description: "The daemon has started but the station has not answered for 2 min; heaters are off and nothing is written. Check the station's power and the fieldbus cable."

      - alert: RtmdWatchdogRearmFailures
        expr: increase(rtmd_watchdog_rearm_failures_total[10m]) > 0
        for: 0m
        labels:
          severity: warning
        annotations:
          summary: "rtmd {{ $labels.instance }}: station watchdog re-arm not read back"
          description: "{{ $value | printf \"%.0f\" }} watchdog re-arms in the last 10 min did not read back (HR 30); after a few in a row the daemon trips (watchdog_not_armed)."

      - alert: RtmdMissedDeadlines
        expr: sum by (instance, job, exported_job) (increase(rtmd_schedule_missed_deadlines_total[30m])) > 0
        for: 0m
        labels:
          severity: warning
        annotations:
          summary: "rtmd {{ $labels.instance }}: {{ $labels.exported_job }} missed deadlines"
          description: "{{ $value | printf \"%.0f\" }} deadlines of the {{ $labels.exported_job }} job did not run on time in the last 30 min (an overloaded host or a station call that hangs)."

      - alert: RtmdReferenceDeviation
        expr: |
          abs(
            rtmd_temperature_celsius{role="control"}
            - on(instance, job) group_left() rtmd_reference_celsius
          ) > 3
          and on(instance, job) rtmd_control_state{rtmd_control_state="auto"} == 1
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "rtmd {{ $labels.instance }}: {{ $labels.channel }} off the reference by more than 3 C"
          description: "{{ $labels.channel }} has deviated from the recipe reference by {{ $value | printf \"%.1f\" }} C for 10 min in auto mode."

      - alert: RtmdSensorMasked
        expr: rtmd_sensor_masked > 0
        for: 1m
        labels:
          severity: warning
        annotations:
          summary: "rtmd {{ $labels.instance }}: thermocouple {{ $labels.channel }} masked"
          description: "{{ $labels.channel }} reads open, short or out of range and is excluded from the observer."

      - alert: RtmdSolverFallbacks
        expr: increase(rtmd_solver_fallbacks_total[30m]) > 0
        for: 0m
        labels:
          severity: warning
        annotations:
          summary: "rtmd {{ $labels.instance }}: the MPC solver needed a fallback"
          description: "{{ $value | printf \"%.0f\" }} control cycles in the last 30 min used the fallback solution."

      - alert: RtmdBusErrorsRising
        expr: sum by (instance, job) (increase(rtmd_bus_errors_total[10m])) >= 3
        for: 0m
        labels:
          severity: warning
        annotations:
          summary: "rtmd {{ $labels.instance }}: station I/O errors rising"
          description: "{{ $value | printf \"%.0f\" }} station I/O errors in the last 10 min."
