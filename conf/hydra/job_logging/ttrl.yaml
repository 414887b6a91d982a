# Job logging of experiments/train.py: messages (the results table included) on stdout as
# they are, and with a time stamp in <run dir>/train.log.
version: 1
formatters:
  plain:
    format: '%(message)s'
  stamped:
    format: '[%(asctime)s] %(message)s'
handlers:
  console:
    class: logging.StreamHandler
    formatter: plain
    stream: ext://sys.stdout
  file:
    class: logging.FileHandler
    formatter: stamped
    filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
root:
  level: INFO
  handlers: [console, file]
disable_existing_loggers: false
