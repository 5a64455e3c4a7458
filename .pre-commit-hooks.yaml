- id: osimlite-validate
  name: osimlite validate (OpenSim models, trials, setups)
  description: Lint OpenSim models (.osim), trials (.trc), motions (.mot/.sto) and IK setups (.xml) with osimlite.validate.
  entry: python -m osimlite.validate
  language: python
  files: \.(osim|trc|mot|sto|xml)$
  types: [file]
  require_serial: true
