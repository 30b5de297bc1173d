name: cheetah
options: {}
