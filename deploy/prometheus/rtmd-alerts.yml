# Alert rules of the rtmd daemon (promtool check rules; unit tests in rtmd-alerts.test.yml).
# Metric names: rtmd/daemon/metrics.py. Thresholds and their reasons:
#   "No successful cycle" = 2 Ts in wall seconds, from the daemon's own gauges
#   (rtmd_control_period_seconds / rtmd_time_scale), so a config with another Ts or a
#   bench at a time scale needs no edit here.
#   Reference band = 3 C: RTM tolerates 2 to 3 C of deviation (shared/spec/scenarios.md);
#   it must hold 10 min, so a ramp's transient lag does not page anyone.
#   Bus errors: the driver retries single timeouts; 3 errors in 10 min is a degrading link.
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

      - alert: RtmdInterlockActive
        expr: rtmd_interlock_active > 0
        for: 0m
        labels:
          severity: critical
        annotations:
          summary: "rtmd {{ $labels.instance }}: interlock {{ $labels.code }} latched"
          description: "Heaters are off; clear the cause, then 'rtmd ctl reset'."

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
