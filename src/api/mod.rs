//! REST and gRPC front ends over one core (DESIGN §5), auth and error mapping.
