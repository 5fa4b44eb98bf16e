//! Planner (DESIGN §4): kernel, linear system, policy iteration, pessimism, rewards, queries.
