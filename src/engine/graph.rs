//! The task graph: built from planned [`TaskSpec`]s, validated (unique ids,
//! known dependencies, no cycles: a cycle is reported with its path), then
//! sealed. A [`SealedGraph`] is the only thing the scheduler accepts; its
//! tasks are in a topological order (dependencies first, ties by id) so that
//! every walk over it is deterministic.

use std::collections::HashMap;

use petgraph::graph::{DiGraph, NodeIndex};

use super::task::{TaskId, TaskSpec};

/// A graph under construction.
pub struct TaskGraph {
    graph: DiGraph<TaskSpec, ()>,
    index: HashMap<TaskId, NodeIndex>,
}

/// A validated, acyclic, topologically ordered task graph.
pub struct SealedGraph {
    tasks: Vec<TaskSpec>,
    index: HashMap<TaskId, usize>,
    deps: Vec<Vec<usize>>,
    dependents: Vec<Vec<usize>>,
}

impl TaskGraph {
    pub fn build(tasks: Vec<TaskSpec>) -> anyhow::Result<Self> {
        let mut graph = DiGraph::new();
        let mut index = HashMap::new();
        for t in tasks {
            let id = t.id.clone();
            let n = graph.add_node(t);
            if index.insert(id.clone(), n).is_some() {
                anyhow::bail!("two tasks have the id {id}");
            }
        }
        let nodes: Vec<NodeIndex> = graph.node_indices().collect();
        for n in nodes {
            let deps = graph[n].deps.clone();
            for d in deps {
                let Some(&dn) = index.get(&d) else {
                    anyhow::bail!("task {} depends on unknown task {d}", graph[n].id);
                };
                graph.add_edge(dn, n, ());
            }
        }
        Ok(TaskGraph { graph, index })
    }

    /// Checks for cycles (naming the path) and freezes the graph.
    pub fn seal(self) -> anyhow::Result<SealedGraph> {
        let TaskGraph { graph, index } = self;
        let n = graph.node_count();
        let deps_of: Vec<Vec<usize>> = (0..n)
            .map(|i| {
                graph[NodeIndex::new(i)]
                    .deps
                    .iter()
                    .map(|d| index[d].index())
                    .collect()
            })
            .collect();
        if let Some(cycle) = find_cycle(&deps_of) {
            let mut path: Vec<String> = cycle
                .iter()
                .map(|&i| graph[NodeIndex::new(i)].id.to_string())
                .collect();
            path.push(path[0].clone());
            anyhow::bail!(
                "cycle in task dependencies: {}",
                path.join(" -> depends on -> ")
            );
        }
        // Kahn's algorithm with a sorted ready set, for a deterministic order.
        let mut indegree: Vec<usize> = deps_of.iter().map(Vec::len).collect();
        let mut ready: std::collections::BTreeSet<(TaskId, usize)> = (0..n)
            .filter(|&i| indegree[i] == 0)
            .map(|i| (graph[NodeIndex::new(i)].id.clone(), i))
            .collect();
        let mut order = Vec::with_capacity(n);
        while let Some(first) = ready.pop_first() {
            let i = first.1;
            order.push(i);
            for e in graph.neighbors_directed(NodeIndex::new(i), petgraph::Direction::Outgoing) {
                let j = e.index();
                indegree[j] -= 1;
                if indegree[j] == 0 {
                    ready.insert((graph[e].id.clone(), j));
                }
            }
        }
        let mut position = vec![0; n];
        for (p, &i) in order.iter().enumerate() {
            position[i] = p;
        }
        let (nodes, _) = graph.into_nodes_edges();
        let mut slots: Vec<Option<TaskSpec>> = nodes.into_iter().map(|n| Some(n.weight)).collect();
        let tasks: Vec<TaskSpec> = order
            .iter()
            .map(|&i| slots[i].take().expect("each node once"))
            .collect();
        let deps: Vec<Vec<usize>> = order
            .iter()
            .map(|&i| {
                let mut d: Vec<usize> = deps_of[i].iter().map(|&j| position[j]).collect();
                d.sort_unstable();
                d.dedup();
                d
            })
            .collect();
        let mut dependents = vec![Vec::new(); n];
        for (i, ds) in deps.iter().enumerate() {
            for &d in ds {
                dependents[d].push(i);
            }
        }
        let index = tasks
            .iter()
            .enumerate()
            .map(|(i, t)| (t.id.clone(), i))
            .collect();
        Ok(SealedGraph {
            tasks,
            index,
            deps,
            dependents,
        })
    }
}

impl SealedGraph {
    /// Tasks in topological order.
    pub fn tasks(&self) -> &[TaskSpec] {
        &self.tasks
    }

    pub fn position(&self, id: &TaskId) -> Option<usize> {
        self.index.get(id).copied()
    }

    pub fn get(&self, id: &TaskId) -> Option<&TaskSpec> {
        self.position(id).map(|i| &self.tasks[i])
    }

    /// Positions of a task's dependencies (all smaller than its own).
    pub fn deps(&self, i: usize) -> &[usize] {
        &self.deps[i]
    }

    pub fn dependents(&self, i: usize) -> &[usize] {
        &self.dependents[i]
    }
}

/// Finds a cycle in a graph given as `deps[i]` = nodes that `i` points to,
/// returning the nodes on it in order (`c[0] -> c[1] -> .. -> c[0]`).
pub fn find_cycle(deps: &[Vec<usize>]) -> Option<Vec<usize>> {
    #[derive(Clone, Copy, PartialEq)]
    enum Mark {
        New,
        OnStack,
        Done,
    }
    let mut mark = vec![Mark::New; deps.len()];
    for start in 0..deps.len() {
        if mark[start] != Mark::New {
            continue;
        }
        // Iterative DFS: (node, next edge to try); the stack is the path.
        let mut stack: Vec<(usize, usize)> = vec![(start, 0)];
        mark[start] = Mark::OnStack;
        while let Some(top) = stack.last_mut() {
            let node = top.0;
            if let Some(&next) = deps[node].get(top.1) {
                top.1 += 1;
                match mark[next] {
                    Mark::New => {
                        mark[next] = Mark::OnStack;
                        stack.push((next, 0));
                    }
                    Mark::OnStack => {
                        let from = stack
                            .iter()
                            .position(|&(n, _)| n == next)
                            .expect("on stack");
                        return Some(stack[from..].iter().map(|&(n, _)| n).collect());
                    }
                    Mark::Done => {}
                }
            } else {
                mark[node] = Mark::Done;
                stack.pop();
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::task::{Action, Resources, TaskContext};
    use std::sync::Arc;

    struct Nothing;
    impl Action for Nothing {
        fn run(&self, _: &mut TaskContext) -> anyhow::Result<()> {
            Ok(())
        }
    }

    fn task(id: &str, deps: &[&str]) -> TaskSpec {
        TaskSpec {
            id: TaskId(id.to_string()),
            stage: id.to_string(),
            group: None,
            version: 1,
            params: serde_json::json!({}),
            resolved: Default::default(),
            inputs: vec![],
            deps: deps.iter().map(|d| TaskId(d.to_string())).collect(),
            tools: vec![],
            aggregate: false,
            resources: Resources::default(),
            action: Arc::new(Nothing),
        }
    }

    #[test]
    fn sealed_order_puts_dependencies_first() {
        let g = TaskGraph::build(vec![task("c", &["b"]), task("b", &["a"]), task("a", &[])])
            .unwrap()
            .seal()
            .unwrap();
        let ids: Vec<&str> = g.tasks().iter().map(|t| t.id.as_str()).collect();
        assert_eq!(ids, ["a", "b", "c"]);
        assert_eq!(g.deps(2), &[1]);
        assert_eq!(g.dependents(0), &[1]);
    }

    #[test]
    fn cycles_are_reported_with_their_path() {
        let e = TaskGraph::build(vec![
            task("a", &["c"]),
            task("b", &["a"]),
            task("c", &["b"]),
            task("d", &[]),
        ])
        .unwrap()
        .seal()
        .err()
        .unwrap()
        .to_string();
        assert!(
            e.contains("a -> depends on -> c -> depends on -> b -> depends on -> a"),
            "{e}"
        );
    }

    #[test]
    fn unknown_dependencies_and_duplicate_ids_are_rejected() {
        assert!(TaskGraph::build(vec![task("a", &["x"])]).is_err());
        assert!(TaskGraph::build(vec![task("a", &[]), task("a", &[])]).is_err());
    }
}
