# Grafana provisioning: the Prometheus that scrapes rtmd (copy to /etc/grafana/provisioning/datasources/).
apiVersion: 1
datasources:
  - name: rtmd Prometheus
    type: prometheus
    uid: rtmd-prometheus
    access: proxy
    url: http://127.0.0.1:9090
    isDefault: false
    jsonData:
      timeInterval: 10s      # the scrape interval of deploy/prometheus/prometheus.yml
