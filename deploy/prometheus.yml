# Scrape example: prometheus --config.file=deploy/prometheus.yml
global:
  scrape_interval: 15s
scrape_configs:
  # A server on this machine (expectd serve --admin-addr 127.0.0.1:9090).
  - job_name: expectd
    metrics_path: /metrics
    static_configs:
      - targets: ["127.0.0.1:9090"]   # its --admin-addr (no token needed there)
  # Pods annotated prometheus.io/scrape=true (deploy/k8s/expectd.yaml).
  - job_name: expectd-kubernetes
    kubernetes_sd_configs:
      - role: pod
    relabel_configs:
      - source_labels: [__meta_kubernetes_pod_annotation_prometheus_io_scrape]
        action: keep
        regex: "true"
      - source_labels: [__address__, __meta_kubernetes_pod_annotation_prometheus_io_port]
        action: replace
        regex: ([^:]+)(?::\d+)?;(\d+)
        replacement: $1:$2
        target_label: __address__
      - source_labels: [__meta_kubernetes_pod_annotation_prometheus_io_path]
        action: replace
        target_label: __metrics_path__
        regex: (.+)
# Example alert rules worth adding: rate(expectd_fault_alarms_total[5m]) > 0;
# rate(expectd_frames_rejected_total{reason="overloaded"}[1m]) > 0;
# histogram_quantile(0.99, sum by (le) (rate(expectd_http_request_duration_seconds_bucket{route="/v1/streams/{stream}/frames"}[5m]))) > 0.005
