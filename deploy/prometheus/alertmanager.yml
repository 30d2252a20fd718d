# Alertmanager routes for rtmd's alerts (deploy/prometheus/rtmd-alerts.yml), by severity:
#   critical: a trip latched (heaters off), heaters not read back off after a trip, no control cycle
#             for 2 Ts, the daemon down. Sent at once and repeated every 15 min while it lasts.
#   warning:  an alarm or a warning of the safety layer (control goes on), a masked sensor, solver
#             fallbacks, bus errors, missed deadlines, a station not answering at start. Grouped
#             and repeated every 4 h.
# While a critical alert fires for a mold, its warnings are held back (inhibit_rules): the trip
# says what matters, the deviations that follow from heaters off are its consequence.
#
# EXAMPLE RECEIVERS: no real address is known here. Both receivers post to a webhook on loopback
# (127.0.0.1:9095), where nothing listens until the site puts something there; replace the urls
# with the plant's own relay (a webhook to the plant's paging or chat system) or swap
# webhook_configs for email_configs with the site's smarthost, e.g.
#     email_configs:
#       - to: shift-lead@plant.example
#         from: rtmd@mold-pc.example
#         smarthost: mail.plant.example:587
# Check after every edit: amtool check-config deploy/prometheus/alertmanager.yml
# Routing check:          amtool config routes test --config.file=deploy/prometheus/alertmanager.yml severity=critical
global:
  resolve_timeout: 5m

route:
  receiver: rtmd-warning          # anything without a known severity goes to the warning receiver
  group_by: [alertname, instance, code]
  group_wait: 30s
  group_interval: 5m
  repeat_interval: 4h
  routes:
    - matchers: ['severity="critical"']
      receiver: rtmd-critical
      group_wait: 0s             # a trip is sent on the first evaluation
      group_interval: 1m
      repeat_interval: 15m
    - matchers: ['severity="warning"']
      receiver: rtmd-warning

inhibit_rules:
  - source_matchers: ['severity="critical"']
    target_matchers: ['severity="warning"']
    equal: [instance]

receivers:
  - name: rtmd-critical
    webhook_configs:
      - url: http://127.0.0.1:9095/rtmd/critical   # EXAMPLE: the site's paging relay
        send_resolved: true
  - name: rtmd-warning
    webhook_configs:
      - url: http://127.0.0.1:9095/rtmd/warning    # EXAMPLE: the site's shift-log or chat relay
        send_resolved: true
