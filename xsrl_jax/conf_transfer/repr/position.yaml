# pendulum only: [x, cos th, sin th] (spec 2.6)
name: position
tag: ""
