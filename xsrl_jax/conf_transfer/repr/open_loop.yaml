# the decision index t only: a blind agent (spec 6.5)
name: open_loop
tag: ""
