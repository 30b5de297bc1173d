# the env state vector (spec 6.5)
name: ground_truth
tag: ""
