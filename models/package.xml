<?xml version="1.0"?>
<package format="2">
  <name>biact_drake</name>
  <version>0.1.0</version>
  <description>Models of the biact-drake simulated Bi-ACT lab: an OpenMANIPULATOR-X-like arm,
  its table and the task scenes.</description>
  <maintainer email="biact-drake@example.org">biact-drake developers</maintainer>
  <license>BSD-3-Clause</license>
</package>
