# Where things live. ROADSFM_DATA_DIR overrides the data folder (the synthetic world's cache goes under it).
root_dir: ${oc.env:PROJECT_ROOT,${roadsfm.launch_dir:}}   # where the command runs (not ${hydra:runtime.cwd}: a sweep resolves this before Hydra's config exists)
data_dir: ${oc.env:ROADSFM_DATA_DIR,${paths.root_dir}/data}
log_dir: ${paths.root_dir}/logs
output_dir: ${hydra:runtime.output_dir}
