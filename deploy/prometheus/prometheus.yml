# Prometheus scrape configuration for rtmd on the mold PC (deploy/install.sh copies it to
# /opt/rtmd/share/prometheus/; merge the scrape job into /etc/prometheus/prometheus.yml, or
# point Prometheus at this file). The daemon's exporter listens on 127.0.0.1:9810 by default
# ([metrics] address/port of the rtmd config); one target per mold for rtmd@NAME instances.
global:
  scrape_interval: 10s      # supervision runs every 1 s, a control cycle every Ts = 200 s
  evaluation_interval: 10s

rule_files:
  - rtmd-alerts.yml

# Alerts go to the Alertmanager on this host (Debian's prometheus-alertmanager listens on
# 127.0.0.1:9093 with /etc/prometheus/alertmanager.yml: install alertmanager.yml from beside this
# file there; its receivers are examples to replace, see its header).
alerting:
  alertmanagers:
    - static_configs:
        - targets: ["127.0.0.1:9093"]

scrape_configs:
  - job_name: rtmd
    scrape_interval: 10s
    scrape_timeout: 5s
    static_configs:
      - targets: ["127.0.0.1:9810"]
        labels:
          mold: reference
