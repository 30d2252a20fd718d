# Prometheus for the HIL bench: scrapes the bench daemon on loopback every second (at S = 20 a
# control cycle is 10 s of wall time). prometheus --config.file=deploy/bench/prometheus.yml
#   --storage.tsdb.path=/tmp/rtmd-bench-tsdb --web.listen-address=127.0.0.1:9090
global:
  scrape_interval: 1s
  evaluation_interval: 1s
rule_files:
  - ../prometheus/rtmd-alerts.yml
scrape_configs:
  - job_name: rtmd
    static_configs:
      - targets: ["127.0.0.1:9810"]
        labels:
          mold: bench
