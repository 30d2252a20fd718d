# promtool test rules rtmd-alerts.test.yml: each alert firing and not firing.
# Series are sampled every 15 s; 'a+bxN' is N steps from a by b.
rule_files:
  - rtmd-alerts.yml
evaluation_interval: 15s

tests:
  # ---- RtmdDown: a target scraped fine, then down for 3 min
  - interval: 15s
    input_series:
      - series: 'up{job="rtmd", instance="mold-pc:9810"}'
        values: '1x8 0x12'
    alert_rule_test:
      - eval_time: 2m
        alertname: RtmdDown
        exp_alerts: []
      - eval_time: 2m45s         # down since 2m15s: pending, not yet 1 min
        alertname: RtmdDown
        exp_alerts: []
      - eval_time: 4m
        alertname: RtmdDown
        exp_alerts:
          - exp_labels: {severity: critical, job: rtmd, instance: "mold-pc:9810"}
            exp_annotations:
              summary: "rtmd exporter mold-pc:9810 is down"
              description: "Prometheus has not scraped the rtmd daemon for 1 min: the daemon or its host is down (the station's watchdog switches the heaters off)."

  # ---- RtmdNoSuccessfulCycle: cycles every 200 s until 600 s, then none
  - interval: 200s
    input_series:
      - series: 'rtmd_last_successful_cycle_timestamp_seconds{job="rtmd", instance="mold-pc:9810"}'
        values: '0 200 400 600 600 600 600 600'
      - series: 'rtmd_control_period_seconds{job="rtmd", instance="mold-pc:9810"}'
        values: '200x7'
      - series: 'rtmd_time_scale{job="rtmd", instance="mold-pc:9810"}'
        values: '1x7'
    alert_rule_test:
      - eval_time: 600s
        alertname: RtmdNoSuccessfulCycle
        exp_alerts: []
      - eval_time: 1000s         # 400 s old: not above 2 Ts
        alertname: RtmdNoSuccessfulCycle
        exp_alerts: []
      - eval_time: 1200s         # 600 s old, above 2 Ts since 1000 s (> 1 min)
        alertname: RtmdNoSuccessfulCycle
        exp_alerts:
          - exp_labels: {severity: critical, job: rtmd, instance: "mold-pc:9810"}
            exp_annotations:
              summary: "rtmd mold-pc:9810: no successful control cycle for 2 Ts"
              description: "The last successful control cycle is 10m 0s old."
  - interval: 15s              # a healthy daemon: the timestamp follows the clock
    input_series:
      - series: 'rtmd_last_successful_cycle_timestamp_seconds{job="rtmd", instance="mold-pc:9810"}'
        values: '0+15x200'
      - series: 'rtmd_control_period_seconds{job="rtmd", instance="mold-pc:9810"}'
        values: '200x200'
      - series: 'rtmd_time_scale{job="rtmd", instance="mold-pc:9810"}'
        values: '1x200'
    alert_rule_test:
      - eval_time: 45m
        alertname: RtmdNoSuccessfulCycle
        exp_alerts: []

  # ---- RtmdNoSuccessfulCycle on a bench at time scale 100: 2 Ts = 4 wall s
  - interval: 1s
    input_series:
      - series: 'rtmd_last_successful_cycle_timestamp_seconds{job="rtmd", instance="bench:9810"}'
        values: '0+2x5 10x120'
      - series: 'rtmd_control_period_seconds{job="rtmd", instance="bench:9810"}'
        values: '200x125'
      - series: 'rtmd_time_scale{job="rtmd", instance="bench:9810"}'
        values: '100x125'
    alert_rule_test:
      - eval_time: 30s           # 20 s old, above 4 s for 16 s only (< 1 min)
        alertname: RtmdNoSuccessfulCycle
        exp_alerts: []
      - eval_time: 90s           # above 4 s since 15 s
        alertname: RtmdNoSuccessfulCycle
        exp_alerts:
          - exp_labels: {severity: critical, job: rtmd, instance: "bench:9810"}
            exp_annotations:
              summary: "rtmd bench:9810: no successful control cycle for 2 Ts"
              description: "The last successful control cycle is 1m 20s old."

  # ---- RtmdTripLatched: overtemp latches at 1 min, reset at 3 min; estop never; a warning and an
  #      alarm of the safety layer (control goes on) never page as a trip
  - interval: 15s
    input_series:
      - series: 'rtmd_trip_active{job="rtmd", instance="mold-pc:9810", code="overtemp"}'
        values: '0x3 1x8 0x8'
      - series: 'rtmd_trip_active{job="rtmd", instance="mold-pc:9810", code="estop"}'
        values: '0x20'
      - series: 'rtmd_alarm_active{job="rtmd", instance="mold-pc:9810", code="deviation_warning", severity="warning"}'
        values: '1x20'
      - series: 'rtmd_alarm_active{job="rtmd", instance="mold-pc:9810", code="sensor_open", severity="alarm"}'
        values: '1x20'
    alert_rule_test:
      - eval_time: 30s
        alertname: RtmdTripLatched
        exp_alerts: []
      - eval_time: 2m
        alertname: RtmdTripLatched
        exp_alerts:
          - exp_labels: {severity: critical, job: rtmd, instance: "mold-pc:9810", code: overtemp}
            exp_annotations:
              summary: "rtmd mold-pc:9810: trip overtemp latched, heaters off"
              description: "The daemon switched every heater off and holds them off (rtmd_outputs_off_confirmed says whether the station read them back off); clear the cause, then 'rtmd ctl reset'."
      - eval_time: 4m
        alertname: RtmdTripLatched
        exp_alerts: []

  # ---- RtmdAlarmActive: a warning and an alarm route as warnings, keeping their own severity;
  #      a trip (also in rtmd_alarm_active, severity trip) is RtmdTripLatched's, not this one's
  - interval: 15s
    input_series:
      - series: 'rtmd_alarm_active{job="rtmd", instance="mold-pc:9810", code="sensor_open", severity="alarm"}'
        values: '0x3 1x16'
      - series: 'rtmd_alarm_active{job="rtmd", instance="mold-pc:9810", code="spread_warning", severity="warning"}'
        values: '0x3 1x2 0x14'     # 30 s only: shorter than the rule's 1 min
      - series: 'rtmd_alarm_active{job="rtmd", instance="mold-pc:9810", code="overtemp", severity="trip"}'
        values: '1x20'
    alert_rule_test:
      - eval_time: 1m30s        # active for 45 s: pending
        alertname: RtmdAlarmActive
        exp_alerts: []
      - eval_time: 4m
        alertname: RtmdAlarmActive
        exp_alerts:
          - exp_labels: {severity: warning, alarm_severity: alarm, job: rtmd, instance: "mold-pc:9810", code: sensor_open}
            exp_annotations:
              summary: "rtmd mold-pc:9810: alarm sensor_open active"
              description: "Control goes on (a failed sensor or heater is left out, a deviation is reported); 'rtmd ctl status' names the channel or heater."
  - interval: 15s
    input_series:
      - series: 'rtmd_alarm_active{job="rtmd", instance="mold-pc:9810", code="deviation_warning", severity="warning"}'
        values: '1x20'
    alert_rule_test:
      - eval_time: 3m
        alertname: RtmdAlarmActive
        exp_alerts:
          - exp_labels: {severity: warning, alarm_severity: warning, job: rtmd, instance: "mold-pc:9810", code: deviation_warning}
            exp_annotations:
              summary: "rtmd mold-pc:9810: warning deviation_warning active"
              description: "Control goes on (a failed sensor or heater is left out, a deviation is reported); 'rtmd ctl status' names the channel or heater."
      - eval_time: 3m
        alertname: RtmdTripLatched
        exp_alerts: []

  # ---- RtmdOutputsNotConfirmedOff: a trip at 1 min, read back off at 1m30s (no alert); a second
  #      trip at 5 min never read back off (alert after 1 min); off-confirmed at 0 outside a trip is fine
  - interval: 15s
    input_series:
      - series: 'rtmd_trip_active{job="rtmd", instance="mold-pc:9810", code="overtemp"}'
        values: '0x3 1x8 0x8 1x20'
      - series: 'rtmd_outputs_off_confirmed{job="rtmd", instance="mold-pc:9810"}'
        values: '0x5 1x6 0x29'
    alert_rule_test:
      - eval_time: 1m15s
        alertname: RtmdOutputsNotConfirmedOff
        exp_alerts: []
      - eval_time: 4m30s        # no trip: the gauge at 0 means nothing
        alertname: RtmdOutputsNotConfirmedOff
        exp_alerts: []
      - eval_time: 5m30s        # not read back for 30 s: pending
        alertname: RtmdOutputsNotConfirmedOff
        exp_alerts: []
      - eval_time: 7m
        alertname: RtmdOutputsNotConfirmedOff
        exp_alerts:
          - exp_labels: {severity: critical, job: rtmd, instance: "mold-pc:9810"}
            exp_annotations:
              summary: "rtmd mold-pc:9810: a trip is latched but the station does not read the heaters back off"
              description: "The enable coil, a duty register or a heater current still reads on 1 min after the trip; the daemon stopped kicking the station's watchdog so the station drops its outputs. Check the station and the contactor on site."

  # ---- RtmdWaitingForStation: waits 1 min (a station booting), later 3 min
  - interval: 15s
    input_series:
      - series: 'rtmd_waiting_for_station{job="rtmd", instance="mold-pc:9810"}'
        values: '1x4 0x8 1x20'
    alert_rule_test:
      - eval_time: 1m
        alertname: RtmdWaitingForStation
        exp_alerts: []
      - eval_time: 4m          # waiting again since 3m15s: pending
        alertname: RtmdWaitingForStation
        exp_alerts: []
      - eval_time: 6m
        alertname: RtmdWaitingForStation
        exp_alerts:
          - exp_labels: {severity: warning, job: rtmd, instance: "mold-pc:9810"}
            exp_annotations:
              summary: "rtmd mold-pc:9810: waiting for the I/O station"
              description: "The daemon has started but the station has not answered for 2 min; heaters are off and nothing is written. Check the station's power and the fieldbus cable."

  # ---- RtmdWatchdogRearmFailures: one failed re-arm at 20 min
  - interval: 1m
    input_series:
      - series: 'rtmd_watchdog_rearm_failures_total{job="rtmd", instance="mold-pc:9810"}'
        values: '0x19 1x40'
    alert_rule_test:
      - eval_time: 15m
        alertname: RtmdWatchdogRearmFailures
        exp_alerts: []
      - eval_time: 25m
        alertname: RtmdWatchdogRearmFailures
        exp_alerts:
          - exp_labels: {severity: warning, job: rtmd, instance: "mold-pc:9810"}
            exp_annotations:
              summary: "rtmd mold-pc:9810: station watchdog re-arm not read back"
              description: "1 watchdog re-arms in the last 10 min did not read back (HR 30); after a few in a row the daemon trips (watchdog_not_armed)."
      - eval_time: 40m
        alertname: RtmdWatchdogRearmFailures
        exp_alerts: []

  # ---- RtmdMissedDeadlines: two control-cycle deadlines missed at 10 min (the scrape renames the
  #      metric's job label to exported_job); supervision never
  - interval: 1m
    input_series:
      - series: 'rtmd_schedule_missed_deadlines_total{job="rtmd", instance="mold-pc:9810", exported_job="control_cycle"}'
        values: '0x9 2x60'
      - series: 'rtmd_schedule_missed_deadlines_total{job="rtmd", instance="mold-pc:9810", exported_job="supervision"}'
        values: '0x70'
    alert_rule_test:
      - eval_time: 5m
        alertname: RtmdMissedDeadlines
        exp_alerts: []
      - eval_time: 20m
        alertname: RtmdMissedDeadlines
        exp_alerts:
          - exp_labels: {severity: warning, job: rtmd, instance: "mold-pc:9810", exported_job: control_cycle}
            exp_annotations:
              summary: "rtmd mold-pc:9810: control_cycle missed deadlines"
              description: "2 deadlines of the control_cycle job did not run on time in the last 30 min (an overloaded host or a station call that hangs)."
      - eval_time: 50m
        alertname: RtmdMissedDeadlines
        exp_alerts: []

  # ---- RtmdReferenceDeviation: T1 4.5 C below the reference for 15 min, T2 within 1 C
  - interval: 1m
    input_series:
      - series: 'rtmd_reference_celsius{job="rtmd", instance="mold-pc:9810"}'
        values: '120x30'
      - series: 'rtmd_temperature_celsius{job="rtmd", instance="mold-pc:9810", channel="T1", role="control"}'
        values: '119x5 115.5x25'
      - series: 'rtmd_temperature_celsius{job="rtmd", instance="mold-pc:9810", channel="T2", role="control"}'
        values: '119x30'
      - series: 'rtmd_temperature_celsius{job="rtmd", instance="mold-pc:9810", channel="T8", role="auxiliary"}'
        values: '100x30'       # auxiliary channels are not held to the band
      - series: 'rtmd_control_state{job="rtmd", instance="mold-pc:9810", rtmd_control_state="auto"}'
        values: '1x30'
    alert_rule_test:
      - eval_time: 10m          # off the band since 6 min: pending
        alertname: RtmdReferenceDeviation
        exp_alerts: []
      - eval_time: 20m
        alertname: RtmdReferenceDeviation
        exp_alerts:
          - exp_labels: {severity: warning, job: rtmd, instance: "mold-pc:9810", channel: T1, role: control}
            exp_annotations:
              summary: "rtmd mold-pc:9810: T1 off the reference by more than 3 C"
              description: "T1 has deviated from the recipe reference by 4.5 C for 10 min in auto mode."
  - interval: 1m               # the same deviation in manual mode: the operator holds the duties
    input_series:
      - series: 'rtmd_reference_celsius{job="rtmd", instance="mold-pc:9810"}'
        values: '120x30'
      - series: 'rtmd_temperature_celsius{job="rtmd", instance="mold-pc:9810", channel="T1", role="control"}'
        values: '115.5x30'
      - series: 'rtmd_control_state{job="rtmd", instance="mold-pc:9810", rtmd_control_state="auto"}'
        values: '0x30'
      - series: 'rtmd_control_state{job="rtmd", instance="mold-pc:9810", rtmd_control_state="manual"}'
        values: '1x30'
    alert_rule_test:
      - eval_time: 20m
        alertname: RtmdReferenceDeviation
        exp_alerts: []

  # ---- RtmdSensorMasked: T3 masked from 1 min on, T4 never
  - interval: 15s
    input_series:
      - series: 'rtmd_sensor_masked{job="rtmd", instance="mold-pc:9810", channel="T3"}'
        values: '0x3 1x16'
      - series: 'rtmd_sensor_masked{job="rtmd", instance="mold-pc:9810", channel="T4"}'
        values: '0x20'
    alert_rule_test:
      - eval_time: 1m30s        # masked for 45 s: pending
        alertname: RtmdSensorMasked
        exp_alerts: []
      - eval_time: 4m
        alertname: RtmdSensorMasked
        exp_alerts:
          - exp_labels: {severity: warning, job: rtmd, instance: "mold-pc:9810", channel: T3}
            exp_annotations:
              summary: "rtmd mold-pc:9810: thermocouple T3 masked"
              description: "T3 reads open, short or out of range and is excluded from the observer."

  # ---- RtmdSolverFallbacks: two fallbacks at 10 and 20 min, then none for an hour
  - interval: 1m
    input_series:
      - series: 'rtmd_solver_fallbacks_total{job="rtmd", instance="mold-pc:9810"}'
        values: '0x10 1x10 2x70'
    alert_rule_test:
      - eval_time: 9m
        alertname: RtmdSolverFallbacks
        exp_alerts: []
      - eval_time: 30m
        alertname: RtmdSolverFallbacks
        exp_alerts:
          - exp_labels: {severity: warning, job: rtmd, instance: "mold-pc:9810"}
            exp_annotations:
              summary: "rtmd mold-pc:9810: the MPC solver needed a fallback"
              description: "2 control cycles in the last 30 min used the fallback solution."
      - eval_time: 80m
        alertname: RtmdSolverFallbacks
        exp_alerts: []

  # ---- RtmdBusErrorsRising: one timeout an hour is tolerated; a burst is not
  - interval: 1m
    input_series:
      - series: 'rtmd_bus_errors_total{job="rtmd", instance="mold-pc:9810", kind="StationTimeout"}'
        values: '0x59 1x30 1+1x10 11x20'
      - series: 'rtmd_bus_errors_total{job="rtmd", instance="mold-pc:9810", kind="StaleDataError"}'
        values: '0x120'
    alert_rule_test:
      - eval_time: 80m
        alertname: RtmdBusErrorsRising
        exp_alerts: []
      - eval_time: 100m         # 9 new timeouts between 90 and 100 min
        alertname: RtmdBusErrorsRising
        exp_alerts:
          - exp_labels: {severity: warning, job: rtmd, instance: "mold-pc:9810"}
            exp_annotations:
              summary: "rtmd mold-pc:9810: station I/O errors rising"
              description: "9 station I/O errors in the last 10 min."
      - eval_time: 115m         # quiet again for more than 10 min
        alertname: RtmdBusErrorsRising
        exp_alerts: []
