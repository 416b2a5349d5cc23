load_from:
  - python_module:
      module_name: h2r_pipeline.definitions
      working_directory: .
