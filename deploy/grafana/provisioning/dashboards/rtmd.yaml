# Grafana provisioning: load the rtmd dashboard from where deploy/install.sh puts it
# (copy to /etc/grafana/provisioning/dashboards/).
apiVersion: 1
providers:
  - name: rtmd
    folder: rtmd
    type: file
    disableDeletion: true
    allowUiUpdates: false
    options:
      path: /opt/rtmd/share/grafana
      foldersFromFilesStructure: false
